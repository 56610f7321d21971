"""Prompt debugging: the Retrieval tab's logic, step by step and with user overrides.

A :class:`RetrievalSession` holds one query scene (task, seed, variation). The user runs the
planner (and may edit S_hat), inspects the dynamic ranking and the coverage view, includes,
excludes or pins demos, looks at the prompt section by section (with a diff against the last
run), runs the LLM, and compares the decoded actions with the expert's for the same scene.

Each reply comes with its heat strip (:func:`heat_strip`): for every action integer the model's
probability, its top alternatives and the field's allowed range. A "what if" (:func:`run_whatif`)
reruns an edited prompt and keeps the earlier reply beside the new one.
"""

from __future__ import annotations

import difflib
import json
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dr_core.exceptions import DRError
from dr_core.predictors import ICLPredictor, PredictorQuery
from dr_core.prompting import Prompt
from dr_core.skills import SkillLabel, format_plan, parse_plan

RANKING_COLUMNS = ["rank", "library", "demo", "task", "visual", "visual (norm)", "plan", "fused", "note"]


@dataclass
class RetrievalSession:
    """Per-browser-session state of the Retrieval tab."""

    task: str = ""
    seed: int = 0
    variation: int | None = None
    instruction: str = ""
    observation: Any = None
    plan: list[SkillLabel] = field(default_factory=list)
    plan_source: str = ""
    exclude: set[str] = field(default_factory=set)
    pin: list[str] = field(default_factory=list)
    ablation: str = "sa-icl"
    last_prompt: str = ""
    prompt: Prompt | None = None
    retrieval: dict[str, Any] | None = None
    reply: str = ""
    parse: dict[str, Any] | None = None
    timings: dict[str, float] = field(default_factory=dict)
    strip: dict[str, Any] | None = None  # heat strip of the last reply (heat_strip)
    retrieve_error: str = ""  # the last Retrieve failed: nothing downstream may use stale state
    whatif: dict[str, Any] | None = None  # the last what-if: edited prompt, reply, strip

    def trace(self) -> dict[str, Any]:
        """The whole trace as JSON-ready data (the Export button)."""
        return {
            "task": self.task,
            "seed": self.seed,
            "variation": self.variation,
            "instruction": self.instruction,
            "plan": [str(s) for s in self.plan],
            "plan_source": self.plan_source,
            "ablation": self.ablation,
            "exclude": sorted(self.exclude),
            "pin": list(self.pin),
            "retrieval": self.retrieval,
            "prompt": self.prompt.to_dict() if self.prompt else None,
            "reply": self.reply,
            "parse": self.parse,
            "heat_strip": self.strip,
            "whatif": self.whatif,
            "timings_s": self.timings,
        }


def load_scene(
    ws: Any, s: RetrievalSession, task: str, seed: int, variation: int | None
) -> np.ndarray | None:
    """Reset the task's env to (seed, variation); returns the query's front image."""
    env = ws.make_env(task, cameras=("front",), image_size=(256, 256))
    try:
        descriptions, obs = env.reset(seed=int(seed), variation=variation)
    finally:
        env.close()
    s.task, s.seed, s.variation = task, int(seed), getattr(env, "variation", variation)
    s.instruction = descriptions[0] if descriptions else task
    s.observation = obs
    s.plan, s.plan_source, s.prompt, s.retrieval, s.reply, s.parse = [], "", None, None, "", None
    s.strip, s.whatif, s.retrieve_error = None, None, ""
    return obs.rgb("front") if "front" in obs.cameras else None


def _require_scene(s: RetrievalSession) -> None:
    if s.observation is None:
        raise DRError("load a query scene first (pick a task and a seed, then Load scene)")


def _predictor(ws: Any, s: RetrievalSession) -> ICLPredictor:
    """The session's method (its ablation with the Settings tab's backends) on the session's
    plan, built by the one factory ``dr eval`` uses."""
    from dr_core.methods import build_predictor, method_view, session_method
    from dr_core.predictors import FixedPlanner

    method = session_method(s.ablation, ws)
    planner = FixedPlanner(s.plan or [], source=s.plan_source or "given")
    return build_predictor(method, method_view(method, ws), planner)


def _query(s: RetrievalSession) -> PredictorQuery:
    return PredictorQuery(instruction=s.instruction, observation=s.observation)


def run_planner(ws: Any, s: RetrievalSession) -> str:
    """Predict S_hat with the configured planner; returns the plan text."""
    _require_scene(s)
    from dr_core.methods import build_planner, method_view, session_method

    method = session_method(s.ablation, ws)
    planner = build_planner(method, method_view(method, ws), task=s.task, seed=s.seed, variation=s.variation)
    t = time.perf_counter()
    s.plan = list(planner.plan(s.instruction, s.observation))
    s.timings["plan"] = time.perf_counter() - t
    s.plan_source = getattr(planner, "source", "planner")
    return format_plan(s.plan)


def set_plan(s: RetrievalSession, text: str) -> None:
    """The user's edit of S_hat (raises SkillLabelError naming the bad step)."""
    s.plan = parse_plan(text)
    s.plan_source = "given"


def retrieve(ws: Any, s: RetrievalSession) -> tuple[list[list[Any]], dict[str, Any]]:
    """The ranking table rows and the coverage view for the current plan and overrides."""
    _require_scene(s)
    p = _predictor(ws, s)
    t = time.perf_counter()
    _, record, result = p.select(s.plan, _query(s), exclude=s.exclude, pin=s.pin)
    s.timings["retrieval"] = time.perf_counter() - t
    s.retrieval = record
    demos = {d.id: d for d in ws.demos()}
    rows = []
    for d in record["demos"]:
        demo = demos.get(d["demo_id"])
        note = "pinned" if d.get("pinned") else ""
        if d.get("library") == "coverage":
            note = f"Score {d['coverage_score']:.3f}; fills {', '.join(d['new_tokens'])}"
        rows.append(
            [
                d.get("rank", ""),
                d.get("library", ""),
                d["demo_id"],
                demo.task if demo else "",
                _fmt(d.get("visual")),
                _fmt(d.get("visual_norm")),
                _fmt(d.get("plan")),
                _fmt(d.get("fused")),
                note,
            ]
        )
    coverage = {
        "plan tokens": record.get("plan_tokens", []),
        "gap after the dynamic library": record.get("gap_before", []),
        "coverage picks": [
            {"demo": d["demo_id"], "Score": d["coverage_score"], "fills": d["new_tokens"]}
            for d in record["demos"]
            if d.get("library") == "coverage"
        ],
        "gap after the coverage library": record.get("gap_after", []),
        # Why a gap can stay open: no demo of the library holds these tokens at all.
        "gap tokens in no library demo": p.library.retriever(p.config.retrieval).tokens_in_no_demo(
            record.get("gap_before", [])
        ),
    }
    return rows, coverage


def retrieve_edited(
    ws: Any, s: RetrievalSession, plan_text: str, exclude: list[str], pin: list[str], ablation: str
) -> tuple[list[list[Any]], dict[str, Any]]:
    """Retrieve with the user's edits (S_hat text, excluded / pinned ids, configuration).

    Everything downstream of the ranking (the retrieval record, the prompt, the reply) is
    cleared first. When the edits are bad (an invalid plan, an unknown demo id) the error is
    kept in ``retrieve_error`` and raised: Build prompt and Run LLM then refuse with it rather
    than build a prompt from the edited plan and the previous ranking."""
    s.retrieval, s.prompt, s.reply, s.parse, s.strip = None, None, "", None, None
    s.retrieve_error = ""
    try:
        if plan_text.strip() and plan_text.strip() != format_plan(s.plan):
            set_plan(s, plan_text)
        s.exclude, s.pin, s.ablation = set(exclude), list(pin), ablation
        return retrieve(ws, s)
    except DRError as e:
        s.retrieval = None
        s.retrieve_error = str(e) or type(e).__name__
        raise


def _require_retrieval(s: RetrievalSession) -> None:
    if s.retrieve_error:
        raise DRError(
            f"the last Retrieve failed ({s.retrieve_error}); fix the plan or the demo ids and "
            "press Retrieve again"
        )


def _fmt(x: Any) -> str:
    return "" if x is None else f"{x:.3f}"


def build_prompt_view(
    ws: Any, s: RetrievalSession, tokenizer: Any = None
) -> tuple[str, list[list[Any]], str]:
    """(prompt text, [section, tokens] rows, unified diff against the previous prompt)."""
    _require_scene(s)
    _require_retrieval(s)
    if s.retrieval is None:
        retrieve(ws, s)
    p = _predictor(ws, s)
    chosen = [d["index"] for d in s.retrieval["demos"]]  # type: ignore[index]
    t = time.perf_counter()
    s.prompt = p.make_prompt(chosen, s.plan, _query(s))
    s.timings["prompt"] = time.perf_counter() - t
    tok = tokenizer or _model_tokens(ws) or _whitespace_tokens
    counts = s.prompt.token_counts(tok)
    rows = [[name, n] for name, n in counts.items()]
    text = s.prompt.text
    diff = (
        "\n".join(
            difflib.unified_diff(
                s.last_prompt.splitlines(), text.splitlines(), "previous run", "this run", lineterm="", n=1
            )
        )
        if s.last_prompt
        else "(first run: nothing to diff)"
    )
    s.last_prompt = text
    return text, rows, diff or "(identical to the previous run)"


def _model_tokens(ws: Any) -> Any:
    """The LLM's own tokenizer where the client offers one (local backends)."""
    count = getattr(ws.llm(), "count_tokens", None)
    return None if count is None else (lambda text: range(count(text)))


def _whitespace_tokens(text: str) -> list[str]:
    # Without the model's tokenizer, count words and punctuation groups as a rough guide.
    import re

    return re.findall(r"\w+|[^\w\s]", text)


def run_llm(ws: Any, s: RetrievalSession) -> tuple[str, str, list[list[Any]]]:
    """(raw reply, parse report text, rows of [step, predicted action, decoded pose, expert
    action]) for the current prompt; ``s.strip`` gets the reply's heat strip."""
    _require_retrieval(s)
    if s.prompt is None:
        build_prompt_view(ws, s)
    s.reply, report, parsed, s.strip = _ask(ws, s, s.prompt)  # type: ignore[arg-type]
    s.parse = parsed.to_dict() if parsed else None
    # What the robot would execute: a relative reply's offsets placed in this scene.
    placed, notes = _predictor(ws, s).place(s.prompt, parsed.actions if parsed else (), _query(s))  # type: ignore[arg-type]
    actions = list(placed)
    if notes:
        report = report + "\n" + "\n".join(f"  note: {n}" for n in notes)
    expert = expert_actions(ws, s)
    rows = []
    for i in range(max(len(actions), len(expert))):
        a = actions[i] if i < len(actions) else None
        pose = ""
        if a is not None:
            pos, quat, grip = ws.codec.decode(a)
            pose = f"({pos[0]:.3f}, {pos[1]:.3f}, {pos[2]:.3f}) {'open' if grip else 'closed'}"
        rows.append(
            [
                i + 1,
                json.dumps(list(a)) if a else "",
                pose,
                json.dumps(list(expert[i])) if i < len(expert) else "",
            ]
        )
    return s.reply, report, rows


def expert_actions(ws: Any, s: RetrievalSession) -> list[tuple[int, ...]]:
    """The scripted expert's keyframe actions for the same scene, encoded with the library's codec."""
    try:
        env = ws.make_env(s.task, render=False)
    except DRError:
        return []
    try:
        demo = env.get_demos(1, seed=s.seed, variation=s.variation)[0]
    except DRError:
        return []
    finally:
        env.close()
    return [kf.action.discrete for kf in demo.segments if kf.action is not None]


# -- token probabilities: the heat strip and the what-if ------------------------------------------

TOP_K = 5  # alternatives shown per action integer


def _ask(ws: Any, s: RetrievalSession, prompt: Prompt) -> tuple[str, str, Any, dict[str, Any]]:
    """(reply, parse report, parse result, heat strip) of one LLM request for ``prompt``."""
    from dr_core.llm.logprobs import LogprobsClient

    p = _predictor(ws, s)
    p.llm = LogprobsClient(p.llm, TOP_K)  # the same request, plus the top alternatives per token
    completion, parsed, error, latency = p.ask(prompt)
    if parsed is not None and s.plan:  # the report warns when the actions don't match the plan
        parsed = parsed.against_plan(len(s.plan))
    s.timings["llm"] = latency
    reply = completion.text if completion is not None else (parsed.reply if parsed else "")
    report = parsed.summary() if parsed else "no reply"
    if error:
        report = f"LLM error: {error}\n{report}"
    lower = None
    if prompt.style == "relative":  # signed offsets from each skill's reference
        from dr_core.prompting.relative import offset_bounds

        lower = [lo for lo, _ in offset_bounds(p.codec)]
    return reply, report, parsed, heat_strip(completion, reply, p.codec.upper, lower)


def heat_strip(completion: Any, reply: str, upper: Any, lower: Any = None) -> dict[str, Any]:
    """JSON-ready heat strip of a reply: each action integer with its probability, its top
    alternatives (each inside or outside the field's allowed range ``0..upper``) and, where
    the grammar ran locally, how many tokens it allowed at the integer's tokens and the
    probability mass the model put on them. ``note`` says why there is none."""
    from dr_core.llm.constraints import ACTION_FIELDS
    from dr_core.llm.logprobs import action_integers

    out: dict[str, Any] = {"reply": reply, "integers": [], "note": ""}
    if completion is None:
        out["note"] = "no completion (the request failed): no token probabilities"
        return out
    lp = getattr(completion, "logprobs", None)
    if not lp:
        out["note"] = f"the {completion.backend} backend gave no token probabilities for this reply"
        return out
    for a in action_integers(completion.text, lp, upper, TOP_K, lower):
        toks = [lp[i] for i in a.tokens]
        counts = [t.allowed_count for t in toks if t.allowed_count is not None]
        masses = [t.allowed_mass for t in toks if t.allowed_mass is not None]
        out["integers"].append(
            {
                "action": a.action,
                "field": ACTION_FIELDS[a.field],
                "value": a.value,
                "start": a.start,
                "end": a.end,
                "prob": a.prob,
                "allowed": [a.low, a.high],
                "alternatives": [
                    {"text": x.text, "prob": x.prob, "inside": x.inside} for x in a.alternatives
                ],
                "tokens": [t.token for t in toks],
                "grammar_allowed_tokens": counts,
                "grammar_mass": min(masses) if masses else None,
            }
        )
    return out


def whatif_text(s: RetrievalSession, drop: list[str] | tuple[str, ...] = ()) -> tuple[str, str]:
    """(system text, user turn) of the current prompt without the demo sections in ``drop``:
    the starting point of a what-if the user edits further."""
    if s.prompt is None:
        raise DRError("build the prompt first (Build prompt), then edit it for a what-if")
    names = {sec.name for sec in s.prompt.sections if sec.kind == "demo"}
    unknown = sorted(set(drop) - names)
    if unknown:
        valid = ", ".join(sorted(names))
        raise DRError(f"no demo section {', '.join(unknown)} in the prompt; valid: {valid}")
    kept = [sec.text for sec in s.prompt.sections[1:] if sec.name not in set(drop)]
    return s.prompt.system, s.prompt.joiner.join(kept)


def _edited_plan(user: str, plan: tuple[str, ...]) -> tuple[str, ...]:
    """The plan of an edited user turn: its last ``plan:`` line when it parses (the relative
    style's reply has one line per skill of it), else the prompt's own."""
    from dr_core.exceptions import SkillLabelError
    from dr_core.skills import parse_plan

    lines = [ln for ln in user.splitlines() if ln.startswith("plan: ")]
    if not lines:
        return plan
    try:
        return tuple(str(x) for x in parse_plan(lines[-1][len("plan: ") :]))
    except SkillLabelError as e:
        raise DRError(
            f"the edited plan line does not parse ({e}); write it as Verb[obj], Verb[obj1, obj2], ..."
        ) from None


def run_whatif(ws: Any, s: RetrievalSession, system: str, user: str) -> dict[str, Any]:
    """Rerun the LLM on an edited prompt; the earlier reply's strip stays beside the new one.

    Returns {"before", "after"} heat strips, the new parse report, and which action integers
    changed (``changed``: [action, field, before, after])."""
    from dr_core.llm.constraints import ACTION_FIELDS
    from dr_core.prompting.icl import PromptSection

    _require_retrieval(s)
    if s.prompt is None:
        raise DRError("build the prompt and run the LLM once first, then edit the prompt for a what-if")
    if not user.strip():
        raise DRError("the edited user turn is empty; it needs at least the query (instruction and scene)")
    if s.strip is None:
        run_llm(ws, s)
    edited = Prompt(
        sections=(
            PromptSection(name="system", kind="system", text=system),
            PromptSection(name="edited user turn", kind="query", text=user),
        ),
        style=s.prompt.style,
        joiner=s.prompt.joiner,
        plan=_edited_plan(user, s.prompt.plan),
    )
    reply, report, parsed, strip = _ask(ws, s, edited)
    before = {(i["action"], i["field"]): i["value"] for i in (s.strip or {}).get("integers", [])}
    after = {(i["action"], i["field"]): i["value"] for i in strip["integers"]}
    changed = [
        [k[0] + 1, k[1], before.get(k), after.get(k)]
        for k in sorted(set(before) | set(after), key=lambda k: (k[0], ACTION_FIELDS.index(k[1])))
        if before.get(k) != after.get(k)
    ]
    s.whatif = {
        "system": system,
        "user": user,
        "reply": reply,
        "report": report,
        "parse": parsed.to_dict() if parsed else None,
        "before": s.strip,
        "after": strip,
        "changed": changed,
    }
    return s.whatif
