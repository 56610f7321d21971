"""A run's table, laid out like the paper's main table, as Markdown, JSON and plotly figures.

Success of a task at one seed is the mean over its test episodes; a task's number is the mean
(and population std) over seeds; a level's (and the overall) number is, per seed, the mean over
its tasks, then the mean and std over seeds, as AGNOSTOS reports them. Values are percentages.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from dr_core.evaluation.paired import paired_difference
from dr_core.evaluation.reference import (
    DIFFERENT_BENCHMARK,
    abbreviation,
    is_agnostos_run,
    reference_grid,
    reference_results,
)
from dr_core.evaluation.store import HARNESS_ERROR, EpisodeRow, RunStore

LEVELS = (1, 2, 3)  # AGNOSTOS's Levels 1 and 2, and the MuJoCo suite's compositional Level 3


def task_level(task: str) -> int | None:
    """1, 2 (MuJoCo suite or AGNOSTOS) or 3 (the suite's compositional tasks) for an unseen
    task, None for a seen one."""
    from dr_core.envs import task_info
    from dr_core.envs.exceptions import UnknownTaskError

    try:
        return task_info(task).level
    except UnknownTaskError:
        from dr_core.envs.agnostos import agnostos_split

        return agnostos_split(task)[1]


def _stat(values: list[float]) -> dict[str, Any]:
    a = np.asarray(values, dtype=float) * 100.0
    return {"mean": float(a.mean()) if a.size else None, "std": float(a.std()) if a.size else None}


def summarize(
    rows: list[EpisodeRow], tasks: tuple[str, ...], methods: list[str], seeds: int
) -> dict[str, Any]:
    """Per method: per task (mean, std over seeds, per-seed rates, episode count), the level
    means and the overall mean, and outcome counts."""
    by: dict[tuple[str, str, int], list[bool]] = {}
    outcomes: dict[str, dict[str, int]] = {}
    for r in rows:
        by.setdefault((r.method, r.task, r.seed), []).append(r.success)
        outcomes.setdefault(r.method, {}).setdefault(r.outcome, 0)
        outcomes[r.method][r.outcome] += 1
    levels = {t: task_level(t) for t in tasks}
    out: dict[str, Any] = {}
    for m in methods:
        per_task: dict[str, Any] = {}
        rate: dict[tuple[str, int], float] = {}
        for t in tasks:
            per_seed = []
            n = 0
            for s in range(seeds):
                eps = by.get((m, t, s))
                if eps:
                    rate[(t, s)] = float(np.mean(eps))
                    per_seed.append(rate[(t, s)])
                    n += len(eps)
            per_task[t] = {**_stat(per_seed), "per_seed": [100.0 * x for x in per_seed], "episodes": n}

        def group(ts: list[str], rate: dict[tuple[str, int], float] = rate) -> dict[str, Any]:
            # A seed counts only when every task of the group has episodes at it.
            per_seed = [
                float(np.mean([rate[(t, s)] for t in ts]))
                for s in range(seeds)
                if ts and all((t, s) in rate for t in ts)
            ]
            return {**_stat(per_seed), "seeds": len(per_seed)}

        out[m] = {
            "tasks": per_task,
            **{f"level{lvl}": group([t for t in tasks if levels[t] == lvl]) for lvl in LEVELS},
            "overall": group(list(tasks)),
            "outcomes": outcomes.get(m, {}),
        }
    return out


def _plan_column(method: dict[str, Any], extras: dict[str, Any], planner: str) -> str:
    """Where a method's plans came from; bs draws its demos at random and never plans."""
    if extras["plan_source"] == "none":
        return "no plan"
    return "oracle plan" if (method.get("planner") or planner) == "expert" else "LLM planner"


def _mean(values: list[float]) -> float | None:
    return float(np.mean(values)) if values else None


def method_extras(metrics: list[dict[str, Any]], tasks: tuple[str, ...], methods: list[str], seeds: int):
    """Per method: plan quality per task (against the expert plan), demos really in the
    prompt, the rotation rounding, and whether its seeds gave different episodes at all."""
    out: dict[str, Any] = {}
    for m in methods:
        rows = [r for r in metrics if r["method"] == m]
        per_task: dict[str, Any] = {}
        for t in tasks:
            q = [r["plan_quality"] for r in rows if r["task"] == t and r.get("plan_quality")]
            per_task[t] = {
                "f1": _mean([x["f1"] for x in q]),
                "exact": _mean([x["exact"] for x in q]),
                "verb_edit": _mean([x["verb_edit"] for x in q]),
                "episodes": len(q),
            }
        q_all = [r["plan_quality"] for r in rows if r.get("plan_quality")]
        demos = [n for r in rows for n in r.get("demos_in_prompt") or []]
        by_scene: dict[tuple[str, int], set[str]] = {}
        for r in rows:
            if r.get("actions_digest"):
                by_scene.setdefault((r["task"], r["episode"]), set()).add(r["actions_digest"])
        multi = [v for k, v in by_scene.items() if sum(1 for r in rows if (r["task"], r["episode"]) == k) > 1]
        differ = sum(len(v) > 1 for v in multi)
        out[m] = {
            "plan_quality": {
                "tasks": per_task,
                "f1": _mean([x["f1"] for x in q_all]),
                "exact": _mean([x["exact"] for x in q_all]),
                "verb_edit": _mean([x["verb_edit"] for x in q_all]),
            },
            "plan_source": next((r["plan_source"] for r in rows if r.get("plan_source")), ""),
            "demos_in_prompt": {
                "mean": _mean([float(n) for n in demos]),
                "min": min(demos) if demos else None,
                "max": max(demos) if demos else None,
                "queries": len(demos),
            },
            "rotation_rounding": sorted({r["rotation_rounding"] for r in rows if r.get("rotation_rounding")}),
            "seeds": {
                "scenes_compared": len(multi),
                "scenes_differing": differ,
                # Every seed of every scene acted identically: the std is over copies.
                "copies": seeds > 1 and bool(multi) and differ == 0,
            },
        }
    return out


def build_report(run_dir: str | Path) -> dict[str, Any]:
    """The JSON report of a run directory."""
    with RunStore.open(run_dir) as store:
        info = store.info()
        cfg = store.config()
        rows = list(store.rows())
        metrics = store.metrics()
    methods = [m["name"] for m in info["methods"]]
    summary = summarize(rows, cfg.tasks, methods, cfg.seeds)
    extras = method_extras(metrics, cfg.tasks, methods, cfg.seeds)
    planners = {m["name"]: _plan_column(m, extras[m["name"]], cfg.run.planner) for m in info["methods"]}
    levels = {t: task_level(t) for t in cfg.tasks}
    expected = cfg.episodes * cfg.seeds * len(cfg.tasks)
    agnostos = is_agnostos_run(cfg.tasks)
    return {
        "run_dir": str(run_dir),
        "config": cfg.to_dict(),  # as this code reads it (a run stored flat reads into run)
        "config_hash": info["config_hash"],
        "code_version": info["code_version"],
        "methods": info["methods"],
        "tasks": [{"name": t, "level": task_level(t)} for t in cfg.tasks],
        "episodes_expected_per_method": expected,
        "episodes_stored": {m: sum(v["episodes"] for v in summary[m]["tasks"].values()) for m in methods},
        "harness_errors": sum(r.outcome == HARNESS_ERROR for r in rows),
        "results": summary,
        "extras": extras,
        "coverage_gain": coverage_gain(rows, info["methods"], cfg.run.planner, levels),
        "planners": planners,
        "seed_variation": cfg.seed_variation,
        "rotation_rounding": cfg.dr_config.codec.rotation_rounding,
        "benchmark_note": None if agnostos else DIFFERENT_BENCHMARK,
        "reference": [r.__dict__ for r in reference_results()] if agnostos else [],
    }


def coverage_gain(
    rows: list[EpisodeRow], methods: list[dict[str, Any]], planner: str, levels: dict[str, int | None]
) -> dict[str, Any] | None:
    """cdl - ddl on the run's own planner (not an oracle-plan row), per level and overall, with
    paired bootstrap intervals; None when the run lacks either method."""
    by_value = {
        m.get("value"): m["name"]
        for m in methods
        if m.get("value") in ("ddl", "cdl") and m.get("planner", planner) == planner
    }
    if set(by_value) != {"ddl", "cdl"}:
        return None
    groups = {f"level{lvl}": [t for t, v in levels.items() if v == lvl] for lvl in LEVELS}
    groups["overall"] = list(levels)
    return {
        "a": by_value["cdl"],
        "b": by_value["ddl"],
        **{
            k: paired_difference(rows, by_value["cdl"], by_value["ddl"], ts).to_dict()
            for k, ts in groups.items()
            if ts
        },
    }


def _fmt(stat: dict[str, Any], with_std: bool = True) -> str:
    if stat.get("mean") is None:
        return "-"
    return f"{stat['mean']:.1f} ± {stat['std']:.1f}" if with_std else f"{stat['mean']:.1f}"


def to_markdown(report: dict[str, Any]) -> str:
    """The paper's layout: one row per method, Level-1 tasks | L-1 | Level-2 tasks | L-2 | All;
    a run with Level-3 tasks has their group and L-3 before All."""
    tasks = report["tasks"]
    by_level = {lvl: [t["name"] for t in tasks if t["level"] == lvl] for lvl in LEVELS}
    other = [t["name"] for t in tasks if t["level"] not in LEVELS]
    shown = [lvl for lvl in LEVELS if lvl < 3 or by_level[lvl]]  # L-1 and L-2 always, as the paper
    level_cols = {f"L-{lvl}": lvl for lvl in shown}
    cols = [c for lvl in shown for c in (*by_level[lvl], f"L-{lvl}")] + [*other, "All"]
    head = ["Method", "Plan", *(abbreviation(c) for c in cols)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    extras = report.get("extras") or {}
    planners = report.get("planners") or {}
    for m in report["methods"]:
        res = report["results"][m["name"]]
        copies = bool(extras.get(m["name"], {}).get("seeds", {}).get("copies"))
        cells = []
        for c in cols:
            if c in level_cols:
                lvl = level_cols[c]
                cells.append(_fmt(res[f"level{lvl}"], not copies) if by_level[lvl] else "-")
            elif c == "All":
                cells.append(_fmt(res["overall"], not copies) + (" (seeds are copies)" if copies else ""))
            else:
                cells.append(_fmt(res["tasks"][c], with_std=False))
        default = "oracle plan" if report["config"]["run"]["planner"] == "expert" else "LLM planner"
        plan = planners.get(m["name"]) or default
        lines.append(
            "| " + " | ".join([m["name"], f"**{plan}**" if plan == "oracle plan" else plan, *cells]) + " |"
        )
    for ref in report.get("reference") or []:
        cells = []
        for c in cols:
            if c in ("L-1", "L-2", "All"):
                mean, std = ref[{"L-1": "level1", "L-2": "level2", "All": "overall"}[c]]
                cells.append(f"{mean:.1f}" + (f" ± {std:.1f}" if std is not None else ""))
            elif c in level_cols:  # AGNOSTOS has no Level 3
                cells.append("-")
            else:
                v = ref["tasks"].get(c)
                cells.append("-" if v is None else f"{v:.1f}")
        lines.append("| " + " | ".join([f"{ref['method']} (published)", "LLM planner", *cells]) + " |")
    cfg = report["config"]
    run = cfg["run"]
    n = report["episodes_expected_per_method"]
    out = [
        f"# Evaluation: grid `{cfg['grid']}`, predictor `{run['predictor']['kind']}`, planner "
        + (
            "`expert` (oracle plan: the expert's own labels)"
            if run["planner"] == "expert"
            else f"`{run['planner']}`"
        )
        + (f", env `{run['env']}`" if run["env"] != "mujoco" else ""),
        "",
        f"Success rate (%) per task (mean over {cfg['seeds']} seed(s)); level and overall columns: "
        f"mean ± std over seeds. {cfg['episodes']} test episode(s) per task and seed, step limit "
        f"{cfg['max_steps'] or 'per task (25)'}. Config hash `{report['config_hash']}`, code "
        f"`{report['code_version']}`.",
        "",
        *lines,
        "",
    ]
    out += _coverage_gain_markdown(report.get("coverage_gain"), shown)
    out += _extras_markdown(report, [*(t for lvl in shown for t in by_level[lvl]), *other])
    partial = {k: v for k, v in report["episodes_stored"].items() if v < n}
    if partial:
        out.append(
            "**Partial run**: "
            + ", ".join(f"{k} {v}/{n}" for k, v in partial.items())
            + " episodes stored; `dr eval --resume` finishes it."
        )
        out.append("")
    if report["harness_errors"]:
        out.append(f"{report['harness_errors']} episode(s) failed inside the harness (retried on resume).")
        out.append("")
    outcome_lines = [
        f"- {m}: " + ", ".join(f"{k} {v}" for k, v in sorted(r["outcomes"].items()))
        for m, r in report["results"].items()
    ]
    out += ["Episode outcomes:", "", *outcome_lines, ""]
    if report["benchmark_note"]:
        out += [f"> {report['benchmark_note']}", ""]
        grid = cfg["grid"]
        try:
            ref = reference_grid(grid)
        except Exception:  # noqa: BLE001 - a grid without published numbers
            ref = {}
        if ref:
            out += [
                "Published AGNOSTOS numbers of this grid (RLBench; for orientation only): "
                + "; ".join(f"{k}: {v[0]:.1f} / {v[1]:.1f} / {v[2]:.1f}" for k, v in ref.items())
                + " (L-1 / L-2 / All).",
                "",
            ]
    return "\n".join(out)


def _coverage_gain_markdown(gain: dict[str, Any] | None, levels: list[int]) -> list[str]:
    if not gain:
        return []
    keys = [(f"L-{lvl}", f"level{lvl}") for lvl in levels] + [("All", "overall")]

    def cell(d: dict[str, Any] | None) -> str:
        if not d or d["mean"] is None:
            return "-"
        return f"{d['mean']:+.1f} [{d['low']:+.1f}, {d['high']:+.1f}] ({d['differing']}/{d['pairs']} differ)"

    return [
        f"What the coverage-aware library adds, {gain['a']} - {gain['b']} (success points over paired "
        "episodes: same task, episode and seed; bootstrap 95% interval, stratified by task; how many "
        "pairs' outcomes differ):",
        "",
        "| | " + " | ".join(k for k, _ in keys) + " |",
        "|" + "---|" * (len(keys) + 1),
        f"| {gain['a']} - {gain['b']} | " + " | ".join(cell(gain.get(v)) for _, v in keys) + " |",
        "",
    ]


def _extras_markdown(report: dict[str, Any], tasks: list[str]) -> list[str]:
    """Plan quality per task, demos in the prompt, what the seeds vary."""
    extras = report.get("extras") or {}
    if not extras:
        return []
    planners = report.get("planners") or {}
    out: list[str] = []
    llm_methods = [m["name"] for m in report["methods"] if planners.get(m["name"]) == "LLM planner"]
    with_q = [m for m in llm_methods if extras[m]["plan_quality"]["f1"] is not None]
    if with_q:
        # Every LLM-planned method of a run plans the same scenes; one row per method anyway,
        # since a seed's jitter can change a plan.
        out += [
            "Plan quality of the LLM planner against the expert (oracle) plan, per task: "
            "skill-token F1 (whole labels as multisets); All: F1 / exact match % / verb-sequence "
            "edit distance.",
            "",
            "| Method | " + " | ".join(abbreviation(t) for t in tasks) + " | All |",
            "|" + "---|" * (len(tasks) + 2),
        ]
        for m in with_q:
            q = extras[m]["plan_quality"]
            cells = ["-" if q["tasks"][t]["f1"] is None else f"{q['tasks'][t]['f1']:.2f}" for t in tasks]
            out.append(
                f"| {m} | "
                + " | ".join(cells)
                + f" | {q['f1']:.2f} / {100 * q['exact']:.0f}% / {q['verb_edit']:.2f} |"
            )
        out.append("")
    out += ["Demos actually in the prompt (ICL) or recomposed from (recomposer), per query:", ""]
    for m in report["methods"]:
        d = extras[m["name"]]["demos_in_prompt"]
        if d["mean"] is None:
            out.append(f"- {m['name']}: no query reached the prompt")
        else:
            out.append(
                f"- {m['name']}: mean {d['mean']:.1f} (min {d['min']}, max {d['max']}, "
                f"{d['queries']} queries)"
            )
    out += [
        "",
        f"Rotation rounding: {report.get('rotation_rounding', 'floor')} "
        "(floor: the paper's appendix; round: X-ICM's code).",
        "",
    ]
    out += [f"What the seeds vary: {report.get('seed_variation', '')}.", ""]
    for m in report["methods"]:
        sd = extras[m["name"]]["seeds"]
        if sd["scenes_compared"]:
            note = " - seeds are copies: its std is not a measurement" if sd["copies"] else ""
            out.append(
                f"- {m['name']}: {sd['scenes_differing']}/{sd['scenes_compared']} scenes acted "
                f"differently across seeds{note}"
            )
    out.append("")
    return out


@contextmanager
def quiet_image_export() -> Iterator[None]:
    """Silence kaleido's browser pipe while a PNG is written: choreographer logs a full traceback
    for a malformed message from Chromium that it then ignores (the image is still written), and
    a user running ``dr eval report`` should not see a traceback for it."""
    loggers = [logging.getLogger(n) for n in ("choreographer", "kaleido", "logistro")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        for lg, level in zip(loggers, levels, strict=True):
            lg.setLevel(level)


def write_figures(report: dict[str, Any], out_dir: Path) -> dict[str, Any]:
    """Per-task bars per method and the ablation curve, as HTML (offline: plotly.js is written
    once beside them); PNG too where plotly's image export (kaleido) works."""
    import plotly.graph_objects as go
    from plotly.offline import get_plotlyjs

    out_dir.mkdir(parents=True, exist_ok=True)
    js = out_dir / "plotly.min.js"
    if not js.exists():
        js.write_text(get_plotlyjs(), encoding="utf-8")
    tasks = [t["name"] for t in report["tasks"]]
    bars = go.Figure()
    for m in report["methods"]:
        res = report["results"][m["name"]]["tasks"]
        bars.add_bar(
            name=m["name"],
            x=[abbreviation(t) for t in tasks],
            y=[res[t]["mean"] for t in tasks],
            error_y={"type": "data", "array": [res[t]["std"] for t in tasks]},
        )
    bars.update_layout(
        barmode="group", title="Success per task", yaxis_title="success (%)", yaxis_range=[0, 105]
    )
    curve = go.Figure()
    names = [m["value"] or m["name"] for m in report["methods"]]
    present = {t["level"] for t in report["tasks"]}
    curves = [(f"level{lvl}", f"Level-{lvl}") for lvl in LEVELS if lvl < 3 or lvl in present]
    for key, label in [*curves, ("overall", "All")]:
        none = {"mean": None, "std": None}  # a report stored before its run had this level
        stats = [report["results"][m["name"]].get(key, none) for m in report["methods"]]
        curve.add_scatter(
            name=label,
            x=names,
            y=[s["mean"] for s in stats],
            error_y={"type": "data", "array": [s["std"] for s in stats]},
            mode="lines+markers",
        )
    curve.update_layout(
        title=f"Ablation: {report['config']['grid']}",
        xaxis_title=report["config"]["grid"],
        yaxis_title="success (%)",
        yaxis_range=[0, 105],
    )
    written: dict[str, Any] = {"html": [], "png": [], "png_note": ""}
    for name, fig in (("per_task", bars), ("ablation", curve)):
        path = out_dir / f"{name}.html"
        fig.write_html(path, include_plotlyjs="directory")
        written["html"].append(str(path))
        try:
            with quiet_image_export():
                fig.write_image(out_dir / f"{name}.png")
            written["png"].append(str(out_dir / f"{name}.png"))
        except Exception as e:  # noqa: BLE001 - kaleido missing or unable to start a browser
            why = " ".join(str(e).split())[:100]  # plotly's message spans lines
            written["png_note"] = f"PNG export unavailable ({type(e).__name__}: {why}); pip install kaleido"
    return written


def write_report(run_dir: str | Path, *, figures: bool = True) -> dict[str, Any]:
    """Write ``report.json``, ``report.md`` and ``figures/`` into the run directory."""
    run_dir = Path(run_dir)
    report = build_report(run_dir)
    if figures:
        report["figures"] = write_figures(report, run_dir / "figures")
    (run_dir / "report.json").write_text(json.dumps(report, indent=1), encoding="utf-8")
    (run_dir / "report.md").write_text(to_markdown(report), encoding="utf-8")
    return report
