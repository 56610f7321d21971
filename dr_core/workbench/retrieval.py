"""Prompt debugging: the Retrieval tab's logic, step by step and with user overrides.

A :class:`RetrievalSession` holds one query scene (task, seed, variation). The user runs the
planner (and may edit S_hat), inspects the dynamic ranking and the coverage view, includes,
excludes or pins demos, looks at the prompt section by section (with a diff against the last
run), runs the LLM, and compares the decoded actions with the expert's for the same scene.

The tab's state is one dependency chain, scene -> plan -> ranking -> prompt -> reply -> what-if.
Each stage keeps the :class:`Basis` it was computed from (the scene, the plan, the predictor
configuration, the excluded and pinned demos); :func:`status` compares those with what the
inputs say now (a :class:`Selection`) and names what changed, so a stage computed for another
scene or plan is shown as stale and no step builds on it. Computing a stage clears the stages
after it; loading a scene clears them all.

Each reply comes with its heat strip (:func:`heat_strip`): for every action integer the model's
probability, its top alternatives and the field's allowed range. A "what if" (:func:`run_whatif`)
reruns an edited prompt and keeps the earlier reply beside the new one.

The slow steps report their stage through a plain callback (:func:`running`), and :func:`stop`
ends one: its result is dropped, and an LLM request in flight is cancelled where the client can
cancel (the worker-process client can).
"""

from __future__ import annotations

import contextlib
import difflib
import json
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dr_core.decompose.skills import SkillLabel, format_plan, parse_plan
from dr_core.exceptions import DRError
from dr_core.recompose.predictors import ICLPredictor, PredictorQuery
from dr_core.recompose.prompting import Prompt

RANKING_COLUMNS = ["rank", "library", "demo", "task", "visual", "visual (norm)", "plan", "fused", "note"]

# The chain of derived stages, upstream first; the scene is the root every stage depends on.
STAGES = ("plan", "ranking", "prompt", "reply", "whatif")
STAGE_LABELS = {
    "plan": "S_hat",
    "ranking": "ranking",
    "prompt": "prompt",
    "reply": "reply",
    "whatif": "what-if",
}
# The step that recomputes a stage (what a stale stage's note tells the user to press).
STAGE_STEPS = {
    "plan": "Run planner (or type a plan)",
    "ranking": "Retrieve",
    "prompt": "Build prompt",
    "reply": "Run LLM",
    "whatif": "Rerun with the edited prompt",
}

Progress = Callable[[str], None]  # told each stage of a slow step, e.g. "ranking the library's demos"


class Cancelled(DRError):
    """The user stopped a step (Stop) before it finished: nothing it computed was kept."""


# -- the tab's state: what each stage was derived from -------------------------------------------


@dataclass(frozen=True, kw_only=True)
class SceneKey:
    """A loaded query scene: the task, the seed, the variation the env used and the one asked
    for (None: the one the seed draws)."""

    task: str
    seed: int
    variation: int | None
    asked: int | None = None

    def __str__(self) -> str:
        return f"{self.task} seed {self.seed}" + (
            "" if self.variation is None else f" variation {self.variation}"
        )

    def selected_by(self, sel: Selection) -> bool:
        """Whether the inputs ``sel`` pick this scene (an explicit variation equal to the one
        the seed drew counts)."""
        if (sel.task, sel.seed) != (self.task, self.seed):
            return False
        return sel.variation == self.variation or (sel.variation is None and self.asked is None)


@dataclass(frozen=True, kw_only=True)
class Selection:
    """What the tab's inputs hold now, whether or not anything was computed for them: the task,
    seed and variation picked (None: the one the seed draws), the predictor configuration, the
    S_hat text and the excluded and pinned demo ids."""

    task: str = ""
    seed: int = 0
    variation: int | None = None
    ablation: str = "sa-icl"
    plan_text: str = ""
    exclude: tuple[str, ...] = ()
    pin: tuple[str, ...] = ()

    def scene_text(self) -> str:
        v = "its seed's variation" if self.variation is None else f"variation {self.variation}"
        return f"{self.task or '(no task)'} seed {self.seed}, {v}"

    def plan(self) -> tuple[str, ...] | None:
        """The S_hat text as labels (None when it does not parse)."""
        try:
            return tuple(str(x) for x in parse_plan(self.plan_text)) if self.plan_text.strip() else ()
        except DRError:
            return None


@dataclass(frozen=True, kw_only=True)
class Basis:
    """What one stage was computed from. Fields a stage does not depend on stay empty (the
    plan stage: only the scene and, for a planner's plan, the planner's settings)."""

    scene: SceneKey
    plan: tuple[str, ...] | None = ()
    config: tuple[tuple[str, str], ...] = ()
    exclude: tuple[str, ...] = ()
    pin: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        return {
            "scene": {"task": self.scene.task, "seed": self.scene.seed, "variation": self.scene.variation},
            "plan": list(self.plan or ()),
            "config": dict(self.config),
            "exclude": list(self.exclude),
            "pin": list(self.pin),
        }

    def differences(self, now: Basis) -> list[str]:
        """Why a stage computed from this basis no longer holds for ``now`` (empty: it holds)."""
        out = []
        if self.scene != now.scene:
            out.append(f"computed for {self.scene}; the scene is now {now.scene}")
        if self.plan != now.plan:
            was = _short_plan(self.plan or ())
            if now.plan is None:
                out.append(f"computed for plan {was}; the S_hat text no longer parses")
            elif not now.plan:
                out.append(f"computed for plan {was}; S_hat is now empty")
            else:
                out.append(f"computed for plan {was}; S_hat now reads {_short_plan(now.plan)}")
        old, new = dict(self.config), dict(now.config)
        for key in [k for k in dict.fromkeys([*old, *new]) if old.get(k) != new.get(k)]:
            out.append(f"computed with {key} {old.get(key, '(none)')}; it is now {new.get(key, '(none)')}")
        for what, a, b in (("excluded", self.exclude, now.exclude), ("pinned", self.pin, now.pin)):
            if a != b:
                out.append(f"computed with {_ids_text(a)} {what}; the {what} ids are now {_ids_text(b)}")
        return out


def _short_plan(plan: Sequence[str], n: int = 4) -> str:
    if not plan:
        return "(none)"
    text = ", ".join(plan[:n])
    return text + (f", … ({len(plan)} skills)" if len(plan) > n else "")


def _ids_text(ids: Sequence[str]) -> str:
    return ", ".join(ids) if ids else "none"


@dataclass(frozen=True)
class StageStatus:
    """One stage against the current inputs. ``state``: ``empty`` (not computed), ``current``,
    ``stale`` (computed from other inputs: ``note`` says which), ``failed`` (the last attempt
    failed: ``note`` says why) or ``edited`` (the plan only: S_hat was edited and not used yet)."""

    stage: str
    state: str
    note: str = ""

    @property
    def stale(self) -> bool:
        return self.state == "stale"


@dataclass
class Job:
    """The slow step in flight in one session: its stage, Stop's flag, and the LLM clients it
    calls (Stop cancels their request)."""

    name: str
    report: Progress | None = None
    thread: int = field(default_factory=threading.get_ident)
    started: float = field(default_factory=time.monotonic)
    stage: str = "starting"
    cancelled: bool = False
    llms: list[Any] = field(default_factory=list)

    def step(self, text: str) -> None:
        """Enter the stage ``text`` (raises Cancelled once Stop was pressed)."""
        self.check()
        self.stage = text
        if self.report is not None:
            self.report(text)

    def detail(self) -> str:
        """How far the LLM request of this step has decoded ("decoded 37 of at most 389
        tokens"), or "" (not decoding, or a backend that does not count)."""
        from dr_core.llm.base import decoding_text

        return decoding_text(self.llms, self.thread)

    def check(self) -> None:
        if self.cancelled:
            raise Cancelled(f"{self.name} was stopped at: {self.stage}; nothing it computed was kept")


_local = threading.local()  # the Job of the step this thread runs (each step runs in its own thread)


def _step(text: str) -> None:
    """Report the stage ``text`` of the step this thread runs (a no-op outside :func:`running`)."""
    job = getattr(_local, "job", None)
    if job is not None:
        job.step(text)


def _check() -> None:
    job = getattr(_local, "job", None)
    if job is not None:
        job.check()


def _uses(client: Any) -> None:
    """Stop may cancel ``client``'s request while this thread's step waits on it."""
    job = getattr(_local, "job", None)
    if job is not None and client is not None and all(c is not client for c in job.llms):
        job.llms.append(client)


@dataclass
class RetrievalSession:
    """Per-browser-session state of the Retrieval tab: the loaded scene, the inputs the last
    step applied (plan, exclude, pin, ablation), and the derived stages with their bases."""

    scene: SceneKey | None = None
    instruction: str = ""
    observation: Any = None
    plan: list[SkillLabel] = field(default_factory=list)
    plan_source: str = ""
    exclude: set[str] = field(default_factory=set)
    pin: list[str] = field(default_factory=list)
    ablation: str = "sa-icl"
    bases: dict[str, Basis] = field(default_factory=dict)  # stage -> what it was computed from
    retrieval: dict[str, Any] | None = None
    ranking: list[list[Any]] = field(default_factory=list)
    coverage: dict[str, Any] | None = None
    retrieve_error: str = ""  # the last Retrieve failed: nothing downstream may use stale state
    prompt: Prompt | None = None
    prompt_tokens: list[list[Any]] = field(default_factory=list)
    prompt_diff: str = ""
    last_prompt: str = ""  # the previous prompt (the diff's left side), kept across scenes
    last_prompt_scene: str = ""  # the scene it was built for
    reply: str = ""
    report: str = ""
    parse: dict[str, Any] | None = None
    strip: dict[str, Any] | None = None  # heat strip of the last reply (heat_strip)
    actions: list[list[Any]] = field(default_factory=list)
    whatif: dict[str, Any] | None = None  # the last what-if: edited prompt, reply, strip
    cleared: str = ""  # what the last Load scene cleared
    timings: dict[str, float] = field(default_factory=dict)
    job: Job | None = None  # the slow step in flight (Stop ends it)

    @property
    def task(self) -> str:
        return self.scene.task if self.scene else ""

    @property
    def seed(self) -> int:
        return self.scene.seed if self.scene else 0

    @property
    def variation(self) -> int | None:
        return self.scene.variation if self.scene else None

    def selection(self) -> Selection:
        """The inputs the last step applied: for callers without widgets (tests, scripts), who
        change ``plan``, ``exclude``, ``pin`` and ``ablation`` directly."""
        return Selection(
            task=self.task,
            seed=self.seed,
            variation=self.variation,
            ablation=self.ablation,
            plan_text=format_plan(self.plan),
            exclude=tuple(sorted(self.exclude)),
            pin=tuple(self.pin),
        )

    def clear(self, stage: str) -> None:
        """Drop ``stage`` and every stage after it in the chain."""
        for st in STAGES[STAGES.index(stage) :]:
            self.bases.pop(st, None)
            if st == "plan":
                self.plan, self.plan_source = [], ""
            elif st == "ranking":
                self.retrieval, self.ranking, self.coverage, self.retrieve_error = None, [], None, ""
            elif st == "prompt":
                self.prompt, self.prompt_tokens, self.prompt_diff = None, [], ""
            elif st == "reply":
                self.reply, self.report, self.parse, self.strip, self.actions = "", "", None, None, []
            else:
                self.whatif = None

    def _commit(self, stage: str, basis: Basis, **values: Any) -> None:
        """Keep a computed stage (clearing the stages after it), unless Stop was pressed."""
        _check()
        self.clear(stage)
        self.cleared = ""  # said once, after Load scene
        for k, v in values.items():
            setattr(self, k, v)
        self.bases[stage] = basis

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
            "computed_from": {st: b.to_dict() for st, b in self.bases.items()},
            "timings_s": self.timings,
        }


# -- the predictor configuration, as a basis records it ------------------------------------------


def _llm_text(spec: dict[str, Any]) -> str:
    return " ".join(f"{k}={v}" for k, v in sorted(spec.items())) or "(default)"


def configuration(ws: Any, ablation: str) -> tuple[tuple[str, str], ...]:
    """The settings a ranking, prompt and reply depend on: the ablation, the LLM, the encoder,
    the retrieval hyperparameters (the Settings tab's) and the rotation rounding."""
    from dr_core.methods import choose

    run = choose(ablation, ws.run)
    items = [("configuration", run.predictor.ablation), ("LLM", _llm_text(dict(run.llm)))]
    items.append(("encoder", run.encoder))
    items += [(k, str(v)) for k, v in sorted(vars(run.predictor.retrieval).items())]
    items.append(("rotation rounding", str(run.codec.rotation_rounding)))
    return tuple(items)


def planner_configuration(ws: Any) -> tuple[tuple[str, str], ...]:
    """The settings a planner's plan depends on (the planner, and the planning LLM)."""
    planner = str(ws.run.planner)
    items = [("planner", planner)]
    if planner != "expert":
        items.append(("planner LLM", _llm_text(ws.planner_spec())))
    return tuple(items)


def _basis(ws: Any, s: RetrievalSession) -> Basis:
    """The basis of a ranking (and the prompt and reply after it) made now from the session's
    applied inputs."""
    assert s.scene is not None
    return Basis(
        scene=s.scene,
        plan=tuple(str(x) for x in s.plan),
        config=configuration(ws, s.ablation),
        exclude=tuple(sorted(s.exclude)),
        pin=tuple(s.pin),
    )


def status(ws: Any, s: RetrievalSession, sel: Selection | None = None) -> dict[str, StageStatus]:
    """Each stage (``scene`` and :data:`STAGES`) against the inputs ``sel`` (default: the
    session's own): whether it is there, and when it is stale, what it was computed for and
    what the inputs say now."""
    sel = sel or s.selection()
    out: dict[str, StageStatus] = {}
    if s.scene is None:
        out["scene"] = StageStatus(
            "scene", "empty", "no scene loaded: pick a task and a seed, then Load scene"
        )
        out.update({st: StageStatus(st, "empty") for st in STAGES})
        return out
    moved = ""
    if not s.scene.selected_by(sel):
        moved = f"computed for {s.scene}; the selection is now {sel.scene_text()} (press Load scene)"
        out["scene"] = StageStatus(
            "scene",
            "stale",
            f"the loaded scene is {s.scene}; the selection is now "
            f"{sel.scene_text()}: press Load scene to load it",
        )
    else:
        out["scene"] = StageStatus("scene", "current", f"loaded: {s.scene}")
    now = Basis(
        scene=s.scene,
        plan=sel.plan(),
        config=configuration(ws, sel.ablation),
        exclude=tuple(sorted(sel.exclude)),
        pin=tuple(sel.pin),
    )
    for st in STAGES:
        b = s.bases.get(st)
        if st == "plan":
            out[st] = _plan_status(ws, s, sel, b, moved)
            continue
        if b is None:
            if st == "ranking" and s.retrieve_error:
                out[st] = StageStatus(st, "failed", f"the last Retrieve failed: {s.retrieve_error}")
            else:
                out[st] = StageStatus(st, "empty")
            continue
        reasons = ([moved] if moved else []) + b.differences(now)
        out[st] = StageStatus(st, "stale", "; ".join(reasons)) if reasons else StageStatus(st, "current")
    return out


def _plan_status(ws: Any, s: RetrievalSession, sel: Selection, b: Basis | None, moved: str) -> StageStatus:
    from dr_core.recompose.predictors import plan_source_label

    typed = sel.plan()
    if b is None:
        if sel.plan_text.strip():
            what = "does not parse yet" if typed is None else "is not used yet"
            return StageStatus(
                "plan", "edited", f"the plan typed in S_hat {what}: Retrieve (or Use this plan) uses it"
            )
        return StageStatus(
            "plan", "empty", f"no plan for {s.scene} yet: press Run planner, or type a plan in S_hat"
        )
    assert s.scene is not None
    now = Basis(scene=s.scene, config=planner_configuration(ws) if b.config else ())
    reasons = ([moved] if moved else []) + b.differences(now)
    if reasons:
        return StageStatus("plan", "stale", "; ".join(reasons))
    if typed is None:
        return StageStatus(
            "plan", "edited", "the S_hat text does not parse: fix it, then Retrieve (or Use this plan)"
        )
    if typed != tuple(str(x) for x in s.plan):
        return StageStatus("plan", "edited", "S_hat was edited: Retrieve (or Use this plan) uses the edit")
    return StageStatus("plan", "current", f"{plan_source_label(s.plan_source)} for {s.scene}")


def require_usable(ws: Any, s: RetrievalSession, sel: Selection, stage: str, action: str) -> str:
    """The state of ``stage`` for a step (``action``) that builds on it: ``current`` or
    ``empty``; raises when it, or a stage it depends on, is stale or failed."""
    states = status(ws, s, sel)
    for st in STAGES[1 : STAGES.index(stage) + 1]:
        x = states[st]
        if x.state == "failed":
            raise DRError(
                f"the last Retrieve failed ({s.retrieve_error}); fix the plan or the demo ids and "
                "press Retrieve again"
            )
        if x.stale:
            steps = [STAGE_STEPS[t] for t in STAGES[STAGES.index(st) : STAGES.index(stage) + 1]]
            raise DRError(
                f"{action} would use a stale {STAGE_LABELS[st]} ({x.note}); press {', then '.join(steps)} "
                "for the current inputs first"
            )
    return states[stage].state


# -- slow steps: stages and Stop -------------------------------------------------------------------


@contextlib.contextmanager
def running(s: RetrievalSession, name: str, report: Progress | None = None) -> Iterator[Job]:
    """Run the step ``name`` of session ``s`` in this thread, telling ``report`` each stage;
    :func:`stop` ends it. A session runs one step at a time."""
    job = s.job
    if job is not None and not job.cancelled:
        raise DRError(
            f"{job.name} is still running ({job.stage}, {time.monotonic() - job.started:.0f} s); "
            "wait for it or press Stop"
        )
    job = Job(name, report)
    s.job, _local.job = job, job
    try:
        yield job
    finally:
        _local.job = None
        if s.job is job:
            s.job = None


def stop(s: RetrievalSession) -> str:
    """End the slow step in flight: nothing it computes is kept, and its LLM request is
    cancelled where the client can cancel. Returns what happened, for the page."""
    job = s.job
    if job is None or job.cancelled:
        return "nothing is running"
    job.cancelled = True
    cancelled = False
    for client in job.llms:  # the model is shared: cancel only the request this step's thread sent
        cancel = getattr(client, "cancel", None)
        if callable(cancel):
            cancelled = bool(cancel(thread=job.thread)) or cancelled
    how = (
        "its LLM request was cancelled"
        if cancelled
        else "the stage in progress ends in the background and its result is dropped"
    )
    return (
        f"**Stopped** {job.name} at: {job.stage} (after {time.monotonic() - job.started:.0f} s); {how}. "
        "Nothing on the page changed."
    )


# -- the steps ------------------------------------------------------------------------------------


def load_scene(
    ws: Any, s: RetrievalSession, task: str, seed: int, variation: int | None
) -> np.ndarray | None:
    """Reset the task's env to (seed, variation); returns the query's front image. Every stage
    derived from the previous scene is cleared (``s.cleared`` says what was)."""
    _step(f"building the {task} scene (MuJoCo) for seed {int(seed)}")
    env = ws.make_env(task, cameras=("front",), image_size=(256, 256))
    try:
        _step(f"resetting {task} to seed {int(seed)} and rendering the front camera")
        descriptions, obs = env.reset(seed=int(seed), variation=variation)
    finally:
        env.close()
    _check()
    had = [STAGE_LABELS[st] for st in STAGES if st in s.bases]
    old = s.scene
    s.clear("plan")
    s.scene = SceneKey(
        task=task, seed=int(seed), variation=getattr(env, "variation", variation), asked=variation
    )
    s.instruction = descriptions[0] if descriptions else task
    s.observation = obs
    listed = ", ".join(had[:-1]) + (" and " if len(had) > 1 else "") + (had[-1] if had else "")
    s.cleared = f"cleared the {listed} of {old}" if old is not None and had else ""
    return obs.rgb("front") if "front" in obs.cameras else None


def _require_scene(s: RetrievalSession, sel: Selection | None = None) -> None:
    if s.observation is None or s.scene is None:
        raise DRError("load a query scene first (pick a task and a seed, then Load scene)")
    if sel is not None and not s.scene.selected_by(sel):
        raise DRError(
            f"the loaded scene is {s.scene} but the selection is now {sel.scene_text()}: press Load scene "
            "to load the selection (or pick the loaded scene again)"
        )


def _predictor(ws: Any, s: RetrievalSession) -> ICLPredictor:
    """The session's method (its ablation with the Settings tab's backends) on the session's
    plan, built by the one factory ``dr eval`` uses."""
    from dr_core.methods import build, choose

    run = choose(s.ablation, ws.run)
    _, predictor = build(run, ws.derive(run), plan=s.plan or [], plan_source=s.plan_source or "given")
    return predictor


def _query(s: RetrievalSession) -> PredictorQuery:
    return PredictorQuery(instruction=s.instruction, observation=s.observation)


def run_planner(ws: Any, s: RetrievalSession, sel: Selection | None = None) -> str:
    """Predict S_hat with the configured planner; returns the plan text."""
    _require_scene(s, sel)
    from dr_core.methods import build_planner, choose

    assert s.scene is not None
    run = choose(s.ablation, ws.run)
    view = ws.derive(run)
    if run.planner == "expert":
        _step(f"the oracle plan: labelling the scripted expert's episode of {s.scene}")
    else:
        _step("building the planning agent (its prompt's examples from the library)")
    planner = build_planner(run, view, task=s.task, seed=s.seed, variation=s.variation)
    llm = getattr(planner, "llm", None)
    if llm is not None:
        _uses(llm)
        _step(
            f"planning with {_model_name(llm)}: {_first_request(llm)}prefill of the instruction, scene "
            "and examples, then decoding the plan"
        )
    t = time.perf_counter()
    plan = list(planner.plan(s.instruction, s.observation))
    s.timings["plan"] = time.perf_counter() - t
    source = getattr(planner, "source", "planner")
    basis = Basis(scene=s.scene, config=planner_configuration(ws) if source != "given" else ())
    s._commit("plan", basis, plan=plan, plan_source=source)
    return format_plan(s.plan)


def set_plan(s: RetrievalSession, text: str) -> None:
    """The user's edit of S_hat (raises SkillLabelError naming the bad step); the ranking and
    everything after it are cleared."""
    _require_scene(s)
    assert s.scene is not None
    plan = parse_plan(text)
    s._commit("plan", Basis(scene=s.scene), plan=plan, plan_source="given")


def use_plan(s: RetrievalSession, sel: Selection) -> None:
    """Use the S_hat text of ``sel`` as the plan of the loaded scene (Use this plan)."""
    _require_scene(s, sel)
    set_plan(s, sel.plan_text)


def _model_name(client: Any) -> str:
    return f"{getattr(client, 'name', 'the LLM')} ({getattr(client, 'model', '?')})"


def _first_request(client: Any) -> str:
    # A worker-process client without a process yet starts one and loads the model first.
    return (
        "starting the model's worker and loading the model, then "
        if getattr(client, "pid", 0) is None
        else ""
    )


def retrieve(ws: Any, s: RetrievalSession) -> tuple[list[list[Any]], dict[str, Any]]:
    """The ranking table rows and the coverage view for the session's plan and overrides."""
    _require_scene(s)
    _step("building the predictor: the skill library, its token index and the demos' visual features")
    p = _predictor(ws, s)
    if p.planner is not None and not s.plan:
        raise DRError(
            f"no plan for {s.scene} yet: press Run planner, or type a plan in S_hat, then Retrieve "
            "(the ranking scores each demo's skills against the plan)"
        )
    basis = _basis(ws, s)
    encoder = getattr(getattr(ws, "run", None), "encoder", "none")
    _step(
        f"ranking {len(p.library.demos)} demos: "
        + ("" if encoder == "none" else f"encoding the query scene ({encoder}), ")
        + "scoring each demo's plan, then the coverage library"
    )
    t = time.perf_counter()
    _, record, result = p.select(s.plan, _query(s), exclude=s.exclude, pin=s.pin)
    s.timings["retrieval"] = time.perf_counter() - t
    _step("the coverage view")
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
    # The gap and the picks first: the plan's whole token list is long and comes last.
    coverage = {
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
        "plan tokens": record.get("plan_tokens", []),
    }
    s._commit("ranking", basis, retrieval=record, ranking=rows, coverage=coverage)
    return rows, coverage


def retrieve_for(ws: Any, s: RetrievalSession, sel: Selection) -> tuple[list[list[Any]], dict[str, Any]]:
    """Retrieve with the inputs ``sel`` (the S_hat text, excluded / pinned ids, configuration).

    The selection must pick the loaded scene. An S_hat text that differs from the plan becomes
    the plan (a given one). When the edits are bad (an invalid plan, an unknown demo id, no
    plan) the ranking and everything after it are cleared and the error is kept in
    ``retrieve_error`` and raised: Build prompt and Run LLM then refuse with it rather than
    build a prompt from the edited plan and the previous ranking."""
    _require_scene(s, sel)
    try:
        typed = sel.plan_text.strip()
        if not typed:
            s.clear("plan")
        elif sel.plan() != tuple(str(x) for x in s.plan):
            set_plan(s, typed)
        s.exclude, s.pin, s.ablation = set(sel.exclude), list(sel.pin), sel.ablation
        return retrieve(ws, s)
    except Cancelled:
        raise
    except DRError as e:
        s.clear("ranking")
        s.retrieve_error = str(e) or type(e).__name__
        raise


def retrieve_edited(
    ws: Any, s: RetrievalSession, plan_text: str, exclude: list[str], pin: list[str], ablation: str
) -> tuple[list[list[Any]], dict[str, Any]]:
    """:func:`retrieve_for` on the loaded scene with these edits."""
    _require_scene(s)
    assert s.scene is not None
    sel = Selection(
        task=s.task,
        seed=s.seed,
        variation=s.variation,
        ablation=ablation,
        plan_text=plan_text,
        exclude=tuple(exclude),
        pin=tuple(pin),
    )
    return retrieve_for(ws, s, sel)


def _fmt(x: Any) -> str:
    return "" if x is None else f"{x:.3f}"


def build_prompt_view(
    ws: Any, s: RetrievalSession, tokenizer: Any = None, sel: Selection | None = None
) -> tuple[str, list[list[Any]], str]:
    """(prompt text, [section, tokens] rows, unified diff against the previous prompt). Without
    a ranking it retrieves first; a stale or failed ranking is refused."""
    sel = sel or s.selection()
    _require_scene(s, sel)
    if require_usable(ws, s, sel, "ranking", "Build prompt") == "empty":
        retrieve_for(ws, s, sel)
    _step("building the prompt from the ranked demos")
    p = _predictor(ws, s)
    chosen = [d["index"] for d in s.retrieval["demos"]]  # type: ignore[index]
    t = time.perf_counter()
    prompt = p.make_prompt(chosen, s.plan, _query(s))
    s.timings["prompt"] = time.perf_counter() - t
    if tokenizer is None:
        llm = ws.llm()
        _uses(llm)
        _step(f"counting tokens per section with {_model_name(llm)}'s tokenizer{_loading(llm)}")
    tok = tokenizer or _model_tokens(ws) or _whitespace_tokens
    counts = prompt.token_counts(tok)
    rows = [[name, n] for name, n in counts.items()]
    text = prompt.text
    scene = str(s.scene)
    before = "previous run" + (f" ({s.last_prompt_scene})" if s.last_prompt_scene not in ("", scene) else "")
    diff = (
        "\n".join(
            difflib.unified_diff(
                s.last_prompt.splitlines(), text.splitlines(), before, "this run", lineterm="", n=1
            )
        )
        if s.last_prompt
        else "(first run: nothing to diff)"
    )
    diff = diff or "(identical to the previous run)"
    s._commit("prompt", s.bases["ranking"], prompt=prompt, prompt_tokens=rows, prompt_diff=diff)
    s.last_prompt, s.last_prompt_scene = text, scene
    return text, rows, diff


def _loading(client: Any) -> str:
    return (
        " (the first request starts the model's worker and loads the model)"
        if getattr(client, "pid", 0) is None
        else ""
    )


def _model_tokens(ws: Any) -> Any:
    """The LLM's own tokenizer where the client offers one (local backends)."""
    count = getattr(ws.llm(), "count_tokens", None)
    return None if count is None else (lambda text: range(count(text)))


def _whitespace_tokens(text: str) -> list[str]:
    # Without the model's tokenizer, count words and punctuation groups as a rough guide.
    import re

    return re.findall(r"\w+|[^\w\s]", text)


def run_llm(ws: Any, s: RetrievalSession, sel: Selection | None = None) -> tuple[str, str, list[list[Any]]]:
    """(raw reply, parse report text, rows of [step, predicted action, decoded pose, expert
    action]) for the current prompt; ``s.strip`` gets the reply's heat strip. Without a prompt
    it builds one; a stale one is refused."""
    sel = sel or s.selection()
    _require_scene(s, sel)
    if require_usable(ws, s, sel, "prompt", "Run LLM") == "empty":
        build_prompt_view(ws, s, sel=sel)
    assert s.prompt is not None
    total = dict((r[0], r[1]) for r in s.prompt_tokens).get("total")
    reply, report, parsed, strip = _ask(ws, s, s.prompt, f"{total} prompt tokens" if total else "the prompt")
    _step("placing the reply's actions in the scene")
    # What the robot would execute: a relative reply's offsets placed in this scene.
    placed, notes = _predictor(ws, s).place(s.prompt, parsed.actions if parsed else (), _query(s))
    actions = list(placed)
    if notes:
        report = report + "\n" + "\n".join(f"  note: {n}" for n in notes)
    _step("the scripted expert's actions for the same scene")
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
    s._commit(
        "reply",
        s.bases["prompt"],
        reply=reply,
        report=report,
        parse=parsed.to_dict() if parsed else None,
        strip=strip,
        actions=rows,
    )
    return s.reply, report, rows


def expert_actions(ws: Any, s: RetrievalSession) -> list[tuple[int, ...]]:
    """The scripted expert's keyframe actions for the same scene, encoded with the library's codec."""
    try:
        env = ws.make_env(s.task, render=False)
    except DRError:
        return []
    try:
        demo = env.get_demos(1, seed=s.seed, variation=s.variation, cameras=())[0]  # poses only
    except DRError:
        return []
    finally:
        env.close()
    return [kf.action.discrete for kf in demo.segments if kf.action is not None]


# -- token probabilities: the heat strip and the what-if ------------------------------------------

TOP_K = 5  # alternatives shown per action integer


def _ask(ws: Any, s: RetrievalSession, prompt: Prompt, what: str) -> tuple[str, str, Any, dict[str, Any]]:
    """(reply, parse report, parse result, heat strip) of one LLM request for ``prompt``
    (``what``: how the stage line names the prompt, e.g. "812 prompt tokens")."""
    from dr_core.llm.logprobs import LogprobsClient

    p = _predictor(ws, s)
    _uses(p.llm)
    _step(
        f"asking {_model_name(p.llm)}: {_first_request(p.llm)}prefill of {what}, then decoding up to "
        f"{_reply_budget(p, prompt)} new tokens"
    )
    p.llm = LogprobsClient(p.llm, TOP_K)  # the same request, plus the top alternatives per token
    completion, parsed, error, latency = p.ask(prompt)
    _check()  # a cancelled request comes back as an error: Stop's, not the model's
    _step("parsing the reply and its token probabilities")
    if parsed is not None and s.plan:  # the report warns when the actions don't match the plan
        parsed = parsed.against_plan(len(s.plan))
    s.timings["llm"] = latency
    reply = completion.text if completion is not None else (parsed.reply if parsed else "")
    report = parsed.summary() if parsed else "no reply"
    if error:
        report = f"LLM error: {error}\n{report}"
    lower = None
    if prompt.style == "relative":  # signed offsets from each skill's reference
        from dr_core.action_text import step_bounds

        lower = [lo for lo, _ in step_bounds(p.codec.upper)]
    return reply, report, parsed, heat_strip(completion, reply, p.codec.upper, lower)


def _reply_budget(p: ICLPredictor, prompt: Prompt) -> int:
    """The most new tokens :meth:`ICLPredictor.ask` lets the reply take (the relative style's
    budget grows with the plan)."""
    if prompt.style != "relative":
        return p.config.max_new_tokens
    from dr_core.recompose.prompting.relative import longest_reply

    return max(p.config.max_new_tokens, len(longest_reply(prompt.plan, p.codec)) + 8)


def heat_strip(completion: Any, reply: str, upper: Any, lower: Any = None) -> dict[str, Any]:
    """JSON-ready heat strip of a reply: each action integer with its probability, its top
    alternatives (each inside or outside the field's allowed range ``0..upper``) and, where
    the grammar ran locally, how many tokens it allowed at the integer's tokens and the
    probability mass the model put on them. ``note`` says why there is none."""
    from dr_core.action_text import ACTION_FIELDS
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
    from dr_core.decompose.skills import parse_plan
    from dr_core.exceptions import SkillLabelError

    lines = [ln for ln in user.splitlines() if ln.startswith("plan: ")]
    if not lines:
        return plan
    try:
        return tuple(str(x) for x in parse_plan(lines[-1][len("plan: ") :]))
    except SkillLabelError as e:
        raise DRError(
            f"the edited plan line does not parse ({e}); write it as Verb[obj], Verb[obj1, obj2], ..."
        ) from None


def run_whatif(
    ws: Any, s: RetrievalSession, system: str, user: str, sel: Selection | None = None
) -> dict[str, Any]:
    """Rerun the LLM on an edited prompt; the earlier reply's strip stays beside the new one.

    Returns {"before", "after"} heat strips, the new parse report, and which action integers
    changed (``changed``: [action, field, before, after])."""
    from dr_core.action_text import ACTION_FIELDS
    from dr_core.recompose.prompting.icl import PromptSection

    sel = sel or s.selection()
    _require_scene(s, sel)
    state = require_usable(ws, s, sel, "reply", "The what-if")
    if s.prompt is None:
        raise DRError("build the prompt and run the LLM once first, then edit the prompt for a what-if")
    if not user.strip():
        raise DRError("the edited user turn is empty; it needs at least the query (instruction and scene)")
    if state == "empty":
        run_llm(ws, s, sel)
    edited = Prompt(
        sections=(
            PromptSection(name="system", kind="system", text=system),
            PromptSection(name="edited user turn", kind="query", text=user),
        ),
        style=s.prompt.style,
        joiner=s.prompt.joiner,
        plan=_edited_plan(user, s.prompt.plan),
    )
    reply, report, parsed, strip = _ask(ws, s, edited, "the edited prompt")
    before = {(i["action"], i["field"]): i["value"] for i in (s.strip or {}).get("integers", [])}
    after = {(i["action"], i["field"]): i["value"] for i in strip["integers"]}
    changed = [
        [k[0] + 1, k[1], before.get(k), after.get(k)]
        for k in sorted(set(before) | set(after), key=lambda k: (k[0], ACTION_FIELDS.index(k[1])))
        if before.get(k) != after.get(k)
    ]
    whatif = {
        "system": system,
        "user": user,
        "reply": reply,
        "report": report,
        "parse": parsed.to_dict() if parsed else None,
        "before": s.strip,
        "after": strip,
        "changed": changed,
    }
    s._commit("whatif", s.bases["reply"], whatif=whatif)
    return whatif
