"""Retrieval quality without an LLM: what the selected demos cover of the expert's plan.

Every test episode has a known expert skill sequence S*. For each retrieval configuration of
the run's grid, the demos selected for the planner's S_hat are scored by the **skill-token
recall** |T(S*) ∩ ∪_d T(S_d)| / |T(S*)| (T: the coverage tokens, verbs and verb bigrams, of
the coverage-aware library), beside the random selection of the same number of demos
(averaged over the evaluation seeds). The **plan match** is how often S_hat equals S*,
beside how often a random library demo's skill sequence does; **plan quality** per task adds
the verb-sequence edit distance and the skill-token F1 of S_hat against S*, for whichever
planner the run configures (the LLM planner by default, on any LLM backend). With ``planner="expert"``,
S_hat is S* by construction (match 1.0), which isolates retrieval from planning.
"""

from __future__ import annotations

import functools
from collections.abc import Collection, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from dr_core.evaluation.grids import make_grid
from dr_core.evaluation.protocol import EvalConfig, draw_test_episodes
from dr_core.evaluation.report import LEVELS, task_level
from dr_core.methods import RANDOM_SEED_BASE, build_planner
from dr_core.retrieve import coverage_tokens
from dr_core.retrieve.selection import select_demos

# The level groups of every table: (level, key suffix, column head); None is every task
_GROUPS: tuple[tuple[int | None, str, str], ...] = (
    *((lvl, f"l{lvl}", f"L-{lvl}") for lvl in LEVELS),
    (None, "all", "All"),
)


def verb_edit_distance(a: Sequence[Any], b: Sequence[Any]) -> int:
    """Levenshtein distance between the verb sequences of two plans."""
    va = [str(x).split("[", 1)[0] for x in a]
    vb = [str(x).split("[", 1)[0] for x in b]
    row = list(range(len(vb) + 1))
    for i, x in enumerate(va, start=1):
        prev, row[0] = row[0], i
        for j, y in enumerate(vb, start=1):
            prev, row[j] = row[j], min(row[j] + 1, row[j - 1] + 1, prev + (x != y))
    return row[-1]


def skill_token_f1(predicted: Sequence[Any], expert: Sequence[Any]) -> float:
    """F1 of the plans' skill tokens: whole labels, ``Verb[objects]``, as multisets (a label
    repeated in both counts as often as the fewer has it)."""
    from collections import Counter

    p, e = Counter(str(x) for x in predicted), Counter(str(x) for x in expert)
    if not p and not e:
        return 1.0
    hit = sum((p & e).values())
    if hit == 0:
        return 0.0
    precision, recall = hit / sum(p.values()), hit / sum(e.values())
    return 2 * precision * recall / (precision + recall)


def plan_metrics(predicted: Sequence[Any], expert: Sequence[Any]) -> dict[str, float]:
    """A plan against the expert's: exact match, verb-sequence edit distance, skill-token F1."""
    pred, exp = [str(x) for x in predicted], [str(x) for x in expert]
    return {
        "exact": float(pred == exp),
        "verb_edit": float(verb_edit_distance(pred, exp)),
        "f1": skill_token_f1(pred, exp),
    }


def _coverage_stats(result: Any, demos: list[Any], library_tokens: Collection[str]) -> dict[str, float]:
    """What the coverage-aware library did for one query: its picks, the plan tokens the dynamic
    demos missed (the gap), how many of those some library demo holds at all (fillable: the
    most any pick can fill), how many the picks filled, and how many tasks the dynamic demos
    come from."""
    gap = set(result.gap_before)
    return {
        "picks": float(len(result.coverage)),
        "gap": float(len(gap)),
        "fillable": float(len(gap & set(library_tokens))),
        "filled": float(len(gap - set(result.gap_after))),
        "dynamic_tasks": float(len({demos[d.index].task for d in result.dynamic})),
    }


def _one_task_cover(plan_tokens: set[str], task_tokens: dict[str, set[str]]) -> bool:
    """Whether the demos of one seen task together hold every token of the plan: then a dynamic
    library that retrieves that task leaves no gap for the coverage-aware library to fill."""
    return any(plan_tokens <= toks for toks in task_tokens.values())


def _mean_stats(cov: dict[str, list[dict[str, float]]]) -> dict[str, dict[str, float]]:
    return {k: {f: float(np.mean([x[f] for x in v])) for f in v[0]} for k, v in cov.items() if v}


def _recall(target: set[str], demos: list[Any], chosen: list[int]) -> float:
    if not target:
        return 1.0
    covered: set[str] = set()
    for i in chosen:
        covered |= coverage_tokens(demos[i].skills)
    return len(target & covered) / len(target)


def _configurations(config: EvalConfig) -> list[dict[str, Any]]:
    """The distinct retrieval settings of the grid's methods (sa-icl retrieves as cdl does)."""
    out: dict[tuple[str, int, int], dict[str, Any]] = {}
    for m in make_grid(config):
        r = m.predictor.retrieval
        selection = m.predictor.selection if config.grid == "components" else "dual"
        key = (selection, r.k_sim, r.k_cov)
        out.setdefault(key, {"name": m.name, "selection": selection, "k_sim": r.k_sim, "k_cov": r.k_cov})
    return list(out.values())


def retrieval_quality(config: EvalConfig, *, workspace: Any = None) -> dict[str, Any]:
    """Recall and plan match per task, level and overall, for each retrieval configuration."""
    from dr_core.workspace import Workspace

    ws = workspace or Workspace(config.run.library, config.run)
    demos = ws.demos()
    library = ws.skill_library()
    configs = _configurations(config)
    retrievers = {
        c["name"]: library.retriever(replace(config.dr_config.retrieval, k_sim=c["k_sim"], k_cov=c["k_cov"]))
        for c in configs
    }
    demo_plans = [tuple(str(s) for s in d.skills if s is not None) for d in demos]
    task_tokens: dict[str, set[str]] = {}
    for d in demos:
        task_tokens.setdefault(d.task, set()).update(coverage_tokens(d.skills))
    per_task: dict[str, Any] = {}
    skipped: dict[str, str] = {}  # task -> why it could not be measured (the others still are)
    for task in config.tasks:
        try:
            env = ws.make_env(task, render=config.run.encoder != "none")
        except Exception as e:  # noqa: BLE001 - one broken task must not lose the others
            skipped[task] = f"{type(e).__name__}: {e}"
            continue
        rec: dict[str, list[float]] = {c["name"]: [] for c in configs}
        rnd: dict[str, list[float]] = {c["name"]: [] for c in configs}
        cov: dict[str, list[dict[str, float]]] = {c["name"]: [] for c in configs}
        match, match_random, ceiling, one_task = [], [], [], []
        plans: list[dict[str, float]] = []
        failures = 0
        try:
            for ep in draw_test_episodes(task, config.episodes, config.episode_seed_base):
                descriptions, obs = env.reset(state=ep.state)
                expert = ws.expert_plan(task, ep.env_seed, ep.variation)
                planner = build_planner(config.run, ws, task=task, seed=ep.env_seed, variation=ep.variation)
                try:
                    plan = list(planner.plan(descriptions[0] if descriptions else "", obs))
                except Exception:  # noqa: BLE001 - a failed plan retrieves with nothing
                    plan = []
                    failures += 1
                plans.append(plan_metrics(plan, expert))
                target = coverage_tokens(expert)
                one_task.append(float(_one_task_cover(coverage_tokens(plan), task_tokens)))
                ceiling.append(_recall(target, demos, list(range(len(demos)))))
                expert_text = tuple(str(s) for s in expert)
                match.append(float(tuple(str(s) for s in plan) == expert_text))
                match_random.append(float(np.mean([p == expert_text for p in demo_plans])))
                feature = library.query_feature(obs)
                for c in configs:
                    r = retrievers[c["name"]]
                    # The predictors' own switch of the component ablations.
                    pick = functools.partial(
                        select_demos, r, plan, feature, k_sim=c["k_sim"], k_cov=c["k_cov"]
                    )
                    # The random baseline's expected recall: its draw under each evaluation seed.
                    seeds = [RANDOM_SEED_BASE + s for s in range(config.seeds)]
                    draws = [pick(selection="random", seed=s).indices for s in seeds]
                    rnd[c["name"]].append(float(np.mean([_recall(target, demos, list(d)) for d in draws])))
                    if c["selection"] == "random":
                        rec[c["name"]].append(rnd[c["name"]][-1])
                        continue
                    result = pick(selection=c["selection"])
                    rec[c["name"]].append(_recall(target, demos, list(result.indices)))
                    if c["selection"] == "dual":
                        cov[c["name"]].append(_coverage_stats(result, demos, r.weights))
        except Exception as e:  # noqa: BLE001 - one broken task must not lose the others
            skipped[task] = f"{type(e).__name__}: {e}"
            continue
        finally:
            env.close()
        per_task[task] = {
            "level": task_level(task),
            "recall": {k: float(np.mean(v)) for k, v in rec.items()},
            "recall_random": {k: float(np.mean(v)) for k, v in rnd.items()},
            "recall_ceiling": float(np.mean(ceiling)),  # the whole library: what no selection beats
            "coverage": _mean_stats(cov),
            "plan_one_task": float(np.mean(one_task)),  # one seen task's demos hold all of S_hat
            "plan_match": float(np.mean(match)),
            "plan_match_random": float(np.mean(match_random)),
            "plan_verb_edit": float(np.mean([p["verb_edit"] for p in plans])),
            "plan_f1": float(np.mean([p["f1"] for p in plans])),
            "plan_failures": failures,
        }

    def level_mean(level: int | None, field: str, name: str | None = None) -> float | None:
        vals = [
            (v[field][name] if name else v[field])
            for v in per_task.values()
            if level is None or v["level"] == level
        ]
        return float(np.mean(vals)) if vals else None

    summary = {
        c["name"]: {
            f"{field}_{lvl_name}": level_mean(lvl, field, c["name"])
            for field in ("recall", "recall_random")
            for lvl, lvl_name, _ in _GROUPS
        }
        for c in configs
    }
    plan = {
        f"{field}_{lvl_name}": level_mean(lvl, field)
        for field in ("plan_match", "plan_match_random", "recall_ceiling", "plan_f1", "plan_verb_edit")
        for lvl, lvl_name, _ in _GROUPS
    }
    return {
        "config": config.to_dict(),
        "configurations": configs,
        "tasks": per_task,
        "skipped": skipped,
        "summary": summary,
        "plan_match": plan,
        "planner": config.run.planner,
        "llm": dict(config.run.llm),
    }


def quality_markdown(result: dict[str, Any]) -> str:
    """The recall table (configuration vs random selection of as many demos) and the plan match."""

    def f(x: float | None) -> str:
        return "-" if x is None else f"{100 * x:.1f}"

    # L-1 and L-2 always, as the paper; L-3 where the run has compositional tasks
    has_l3 = any(v["level"] == 3 for v in result["tasks"].values())
    shown = [(g, head) for lvl, g, head in _GROUPS if lvl != 3 or has_l3]
    groups, heads = [g for g, _ in shown], [head for _, head in shown]

    def cells(d: dict[str, Any], field: str) -> str:
        return " | ".join(f(d.get(f"{field}_{g}")) for g in groups)

    lines = [
        "# Retrieval quality (no LLM)",
        "",
        "Skill-token recall (%) of the expert plan's coverage tokens by the selected demo set; "
        "random: as many demos drawn at random.",
        "",
        "| Configuration | selection | k_sim | k_cov | "
        + " | ".join(heads)
        + " | "
        + " | ".join(f"random {h}" for h in heads)
        + " |",
        "|---|---|---|---|" + "---|" * (2 * len(groups)),
    ]
    for c in result["configurations"]:
        s = result["summary"][c["name"]]
        lines.append(
            f"| {c['name']} | {c['selection']} | {c['k_sim']} | {c['k_cov']} | {cells(s, 'recall')} | "
            f"{cells(s, 'recall_random')} |"
        )
    p = result["plan_match"]
    lines.append(
        f"| whole library (ceiling) | - | - | - | {cells(p, 'recall_ceiling')} |" + " |" * len(groups)
    )
    note = (
        " (expert planner: S_hat is the expert plan by construction)" if result["planner"] == "expert" else ""
    )
    lines += [
        "",
        f"Plan match (%): S_hat == expert plan{note}; random: a random library demo's skill sequence.",
        "",
        "| | " + " | ".join(heads) + " |",
        "|---|" + "---|" * len(groups),
        f"| planner ({result['planner']}) | {cells(p, 'plan_match')} |",
        f"| random demo | {cells(p, 'plan_match_random')} |",
        "",
    ]
    planner = (
        "oracle plan (expert)" if result["planner"] == "expert" else f"LLM planner ({_llm_name(result)})"
    )
    lines += [
        f"Plan quality per task against the expert plan, planner: {planner}. Exact match (%), "
        "verb-sequence edit distance (mean), skill-token F1 (whole labels as multisets, mean).",
        "",
        "| Task | level | exact | verb edit | skill-token F1 | failed plans |",
        "|---|---|---|---|---|---|",
    ]
    for task, v in result["tasks"].items():
        lines.append(
            f"| {task} | {v['level'] or '-'} | {f(v['plan_match'])} | {v['plan_verb_edit']:.2f} | "
            f"{v['plan_f1']:.3f} | {v.get('plan_failures', 0)} |"
        )
    lines.append(
        f"| **all** | | {f(p['plan_match_all'])} | {p['plan_verb_edit_all']:.2f} | {p['plan_f1_all']:.3f} | |"
    )
    lines.append("")
    lines += _coverage_lines(result)
    for task, why in (result.get("skipped") or {}).items():
        lines.append(f"- **{task} not measured**: {why}")
    return "\n".join(lines)


def _llm_name(result: dict[str, Any]) -> str:
    llm = result.get("llm") or {}
    return ", ".join(f"{v}" for k, v in llm.items() if k in ("backend", "model", "runtime")) or "?"


def _coverage_lines(result: dict[str, Any]) -> list[str]:
    """Per task: the coverage library's picks, the gap tokens it filled, the dynamic demos' tasks."""
    names = sorted({n for v in result["tasks"].values() for n in v.get("coverage", {})})
    lines: list[str] = []
    for name in names:
        lines += [
            f"Coverage-aware library ({name}), per task, means over episodes: picks = demos it adds; "
            "gap = plan tokens the dynamic demos miss; fillable = gap tokens some library demo "
            "holds (the most any pick can fill); filled = gap tokens the picks cover; "
            "one task = how often one seen task's demos hold every plan token (retrieving that "
            "task then leaves no gap); dyn. tasks = distinct tasks among the dynamic demos.",
            "",
            "| Task | level | picks | gap | fillable | filled | one task | dyn. tasks | recall | random |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        with_picks = fillable = one_task = 0
        for task, v in result["tasks"].items():
            c = v.get("coverage", {}).get(name)
            if c is None:
                continue
            with_picks += c["picks"] > 0
            fillable += c.get("fillable", 0.0) > 0
            one_task += v.get("plan_one_task", 0.0) > 0
            lines.append(
                f"| {task} | {v['level'] or '-'} | {c['picks']:.1f} | {c['gap']:.1f} | "
                f"{c.get('fillable', float('nan')):.1f} | {c['filled']:.1f} | "
                f"{100 * v.get('plan_one_task', float('nan')):.0f}% | {c['dynamic_tasks']:.1f} | "
                f"{100 * v['recall'][name]:.1f} | {100 * v['recall_random'][name]:.1f} |"
            )
        n = len(result["tasks"])
        lines += [
            "",
            f"Tasks where the coverage library adds demos: {with_picks} of {n}; with a gap some "
            f"library demo can fill: {fillable} of {n}; whose plan one seen task's demos hold whole: "
            f"{one_task} of {n}.",
            "",
        ]
    return lines
