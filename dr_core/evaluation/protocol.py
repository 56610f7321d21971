"""The AGNOSTOS protocol shape: fixed test episodes per task, replayed from stored initial states.

A run evaluates every method of a grid on the same scenes: test episode ``i`` of a task is the
env reset with seed ``episode_seed_base + i``, and its initial state (``env.get_state()``) is
stored in the run directory once, then replayed with ``env.reset(state=...)``. Evaluation seeds
(3 by default, as in AGNOSTOS) repeat the whole set; a seed changes what is random in a method
(the random-demo baseline's draw, the LLM's sampling seed) and, so that seeds are not copies
of one deterministic episode, the scene by a few millimetres (``pose_jitter_mm``).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from dr_core.config import DRConfig
from dr_core.evaluation.exceptions import EvalError
from dr_core.methods import RANDOM_SEED_BASE
from dr_core.run_config import PredictorConfig, RunConfig

EPISODE_SEED_BASE = 10_000  # far from the library builder's demo seeds, so no test scene is a demo's


def _rlbench_tasks(items: list[str]) -> tuple[str, ...]:
    """AGNOSTOS task names (RLBench's spelling) from its splits or a list."""
    from dr_core.envs.agnostos import AGNOSTOS_TASKS, agnostos_tasks

    splits = {
        "seen": agnostos_tasks("seen"),
        "unseen": agnostos_tasks("unseen"),
        "unseen_l1": agnostos_tasks(level=1),
        "unseen_l2": agnostos_tasks(level=2),
        "all": AGNOSTOS_TASKS,
    }
    out: list[str] = []
    for item in items:
        if item == "unseen_l3":  # the MuJoCo suite's own compositional tasks: not AGNOSTOS tasks
            raise EvalError(
                "the rlbench env has no Level-3 split (AGNOSTOS has Levels 1 and 2); splits: "
                + ", ".join(splits)
            )
        names = splits.get(item, (item,))
        for name in names:
            if name not in AGNOSTOS_TASKS:
                raise EvalError(
                    f"unknown AGNOSTOS task or split {name!r}; splits: {', '.join(splits)}; tasks: "
                    f"{', '.join(AGNOSTOS_TASKS)}"
                )
            if name not in out:
                out.append(name)
    return tuple(out)


def resolve_tasks(spec: str | Sequence[str], env: str = "mujoco") -> tuple[str, ...]:
    """Task names from a split (seen, unseen, unseen_l1, unseen_l2, unseen_l3, all) or a comma
    list: the MuJoCo suite's registry, or with ``env="rlbench"`` the AGNOSTOS lists (no Level 3)."""
    from dr_core.envs import SPLITS
    from dr_core.envs import resolve_tasks as suite_tasks
    from dr_core.envs.exceptions import UnknownTaskError

    items = [s.strip() for s in (spec.split(",") if isinstance(spec, str) else spec) if s.strip()]
    if not items:
        raise EvalError(f"no tasks given; give a split ({', '.join(SPLITS)}) or task names")
    if env == "rlbench":
        return _rlbench_tasks(items)
    try:
        return tuple(suite_tasks(items))
    except UnknownTaskError as e:
        raise EvalError(str(e)) from None


def _positive(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise EvalError(f"{name} must be an integer >= 1, got {value!r}")


# The run settings a run directory's config held flat before they were one tree.
_FLAT_RUN_KEYS = frozenset(
    {"library", "predictor", "planner", "ablation", "encoder", "llm", "dr", "env", "prompt_style"}
)


def _nest_flat_run(d: dict[str, Any]) -> dict[str, Any]:
    """A flat stored config with its run settings gathered into ``run``."""
    flat = {k: d.pop(k) for k in list(d) if k in _FLAT_RUN_KEYS}
    dr = DRConfig.from_dict(flat.get("dr") or {})
    run = RunConfig(
        env=flat.get("env", "mujoco"),
        library=flat.get("library", ""),
        planner=flat.get("planner", "llm"),
        predictor=PredictorConfig(
            kind=flat.get("predictor", "icl"),
            ablation=flat.get("ablation", "sa-icl"),
            prompt_style=flat.get("prompt_style"),
            retrieval=dr.retrieval,
        ),
        llm=flat.get("llm", {"backend": "embedded"}),
        encoder=flat.get("encoder", "efficientnet-lite0"),
        codec=dr.codec,
    )
    return {**d, "run": run}


@dataclass(frozen=True, kw_only=True)
class EvalConfig:
    """Everything that defines a run's numbers (its hash names the run's results): the base
    ``run`` that every method of the grid overrides (its library, env, planner, predictor, LLM,
    encoder and codec) and the protocol around it.

    ``run.llm`` holds :class:`dr_core.llm.LLMSpec` fields except recording, which the run
    directory owns. ``grid_values`` overrides a grid's values.
    """

    run: RunConfig
    tasks: tuple[str, ...]
    seeds: int = 3
    episodes: int = 25
    max_steps: int | None = None  # None: each task's own limit (25, as AGNOSTOS)
    requery_every: int | None = None
    grid: str = "components"
    grid_values: tuple[str, ...] = ()
    episode_seed_base: int = EPISODE_SEED_BASE
    # RLBench: a folder of stored test episodes (<task>/all_variations/episodes/episode<i>, the
    # AGNOSTOS protocol), replayed with reset_to_demo; empty: scenes drawn from seeds.
    test_set: str = ""
    # What a seed varies physically: every object's x and y moved by up to this many mm
    # (uniform, drawn per (episode, seed)) from the stored scene. 0: seeds replay one scene.
    pose_jitter_mm: float = 3.0
    oracle_row: bool = True  # with the LLM planner, also run the last method on the oracle plan
    llm_weights: str = ""  # the embedded model's weights, e.g. "tuned (lora-1a2b3c4d)" (set at init)

    def __post_init__(self) -> None:
        from dr_core.evaluation.grids import GRIDS

        run = self.run
        if isinstance(run, Mapping):
            run = RunConfig.from_dict(run)
        if not isinstance(run, RunConfig):
            raise EvalError(f"run must be a RunConfig or a mapping of its settings, got {type(run).__name__}")
        if not run.library:
            raise EvalError("an evaluation needs its library: run.library is empty")
        if not (isinstance(self.pose_jitter_mm, int | float) and 0 <= self.pose_jitter_mm <= 20):
            raise EvalError(f"pose_jitter_mm must be a number in 0..20 (mm), got {self.pose_jitter_mm!r}")
        object.__setattr__(self, "tasks", resolve_tasks(self.tasks, run.env))
        object.__setattr__(self, "grid_values", tuple(str(v) for v in self.grid_values))
        _positive("seeds", self.seeds)
        _positive("episodes", self.episodes)
        if self.max_steps is not None:
            _positive("max_steps", self.max_steps)
        if self.requery_every is not None:
            _positive("requery_every", self.requery_every)
        if self.grid not in GRIDS:
            raise EvalError(f"unknown grid {self.grid!r}; valid: {', '.join(GRIDS)}")
        if {"record_path", "record_mode"} & set(run.llm):
            raise EvalError("llm settings must not name record_path/record_mode: the run directory records")
        from dr_core.llm import LLMSpec

        spec = LLMSpec.from_dict(run.llm)
        if spec.backend == "embedded":
            from dr_core.llm.embedded import resolve_runtime

            # The two runtimes give different replies: the run's hash must say which one ran.
            run = run.override(llm={**run.llm, "runtime": resolve_runtime(spec.runtime)})
            if not self.llm_weights:
                from dr_core.llm.embedded import resolve_model

                # So do tuned and untuned weights, and two trainings: the hash holds the adapter.
                object.__setattr__(self, "llm_weights", resolve_model(spec.model)[1])
        object.__setattr__(self, "run", run)

    @property
    def dr_config(self) -> DRConfig:
        return self.run.dr_config

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["run"], d["tasks"], d["grid_values"] = self.run.to_dict(), list(self.tasks), list(self.grid_values)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> EvalConfig:
        """The config of :meth:`to_dict`, or of a run directory written before the run settings
        were one tree (their flat keys are read into ``run``)."""
        if not isinstance(d, Mapping):
            raise EvalError(f"eval settings are a mapping, got {type(d).__name__}")
        kw = dict(d)
        if "run" not in kw and _FLAT_RUN_KEYS & set(kw):
            kw = _nest_flat_run(kw)
        known = {f.name for f in fields(cls)}
        unknown = set(kw) - known
        if unknown:
            raise EvalError(f"unknown eval settings {sorted(unknown)}; valid: {', '.join(sorted(known))}")
        for k in ("tasks", "grid_values"):
            if k in kw:
                kw[k] = tuple(kw[k])
        return cls(**kw)

    def config_hash(self) -> str:
        """A short hash of the settings that decide the numbers (the library by content path)."""
        text = json.dumps(self.to_dict(), sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    @property
    def seed_variation(self) -> str:
        """What differs between this run's evaluation seeds, in words (for the report)."""
        parts = []
        if self.pose_jitter_mm > 0 and self.run.env == "mujoco":
            parts.append(
                f"object poses jittered by up to ±{self.pose_jitter_mm:g} mm in x and y per seed "
                "(uniform, drawn per episode and seed)"
            )
        parts.append(f"the random baseline's demo draw (seed {RANDOM_SEED_BASE} + s, anew for every query)")
        parts.append("the LLM's sampling seed (decoding is greedy, so only a changed prompt changes a reply)")
        return "; ".join(parts)


@dataclass(frozen=True, kw_only=True)
class TestEpisode:
    """One stored test scene: the env seed it was drawn with and its exact initial state."""

    __test__ = False  # not a pytest class

    task: str
    index: int  # 0-based episode number within the task
    env_seed: int
    variation: int
    state: Mapping[str, Any] = field(repr=False)

    def to_dict(self) -> dict[str, Any]:
        return {
            "task": self.task,
            "index": self.index,
            "env_seed": self.env_seed,
            "variation": self.variation,
            "state": dict(self.state),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TestEpisode:
        return cls(
            task=d["task"],
            index=int(d["index"]),
            env_seed=int(d["env_seed"]),
            variation=int(d["variation"]),
            state=d["state"],
        )


def jitter_scene(env: Any, state: Mapping[str, Any], rng: np.random.Generator, mm: float) -> dict[str, Any]:
    """``state`` with every task object's x and y moved by up to ``mm`` millimetres.

    Free objects move through their free joint, fixed ones (bins, cabinets, targets) through
    their root body's pose; the result is the env's own snapshot of the moved scene, so the
    episode replays it exactly.
    """
    env.reset(state=state)
    sim = env.sim
    moved = False
    fixed = set(state.get("fixed_bodies", {}))
    for name in env.task.objects:
        d = rng.uniform(-mm, mm, size=2) / 1000.0
        try:
            adr = sim.model.joint(f"{name}_free").qposadr[0]
        except KeyError:
            adr = None
        if adr is not None:
            sim.data.qpos[adr : adr + 2] += d
            moved = True
        elif name in fixed:
            sim.model.body_pos[sim.body_id(name)][:2] += d
            moved = True
    if not moved:
        return dict(state)
    sim.forward()
    return env.get_state()


def stored_rlbench_episodes(root: str | Path, task: str, n: int) -> list[TestEpisode]:
    """The first ``n`` stored test episodes of ``task`` under an AGNOSTOS/RLBench test set."""
    folder = Path(root) / task / "all_variations" / "episodes"
    eps = [folder / f"episode{i}" for i in range(n)]
    missing = [str(e) for e in eps if not e.is_dir()]
    if missing:
        raise EvalError(f"the test set lacks {len(missing)} episode folder(s) of {task}, e.g. {missing[0]}")
    out = []
    for i, e in enumerate(eps):
        variation = 0
        vfile = e / "variation_number.pkl"
        if vfile.exists():
            from dr_core.decompose.importers.rlbench_pickle import safe_load

            try:
                variation = int(safe_load(vfile))
            except Exception:  # noqa: BLE001 - an unreadable number leaves variation 0
                variation = 0
        out.append(
            TestEpisode(task=task, index=i, env_seed=i, variation=variation, state={"episode": str(e)})
        )
    return out


def draw_test_episodes(
    task: str, n: int, seed_base: int = EPISODE_SEED_BASE, env_backend: str = "mujoco"
) -> list[TestEpisode]:
    """Reset ``task`` with seeds ``seed_base .. seed_base + n - 1`` and keep each initial state.

    On RLBench a scene is kept as its seed and variation (RLBench cannot snapshot a scene):
    the episode is replayed by resetting with them."""
    from dr_core.envs import make_env

    rlbench = env_backend == "rlbench"
    env = make_env(task, "rlbench") if rlbench else make_env(task, render=False)
    try:
        out = []
        for i in range(n):
            env.reset(seed=seed_base + i)
            state = env.get_state()
            variation = int(state.get("variation") or 0)
            out.append(
                TestEpisode(
                    task=task,
                    index=i,
                    env_seed=seed_base + i,
                    variation=variation,
                    state={} if rlbench else state,
                )
            )
        return out
    finally:
        env.close()


def episodes_path(run_dir: str | Path, task: str) -> Path:
    return Path(run_dir) / "episodes" / f"{task}.json"


def load_or_draw_test_episodes(run_dir: str | Path, config: EvalConfig) -> dict[str, list[TestEpisode]]:
    """The run's test episodes: read from ``run_dir/episodes/<task>.json`` where stored (so a
    resumed or re-reported run replays exactly the same scenes), drawn and stored otherwise."""
    out: dict[str, list[TestEpisode]] = {}
    for task in config.tasks:
        path = episodes_path(run_dir, task)
        if path.exists():
            data = json.loads(path.read_text(encoding="utf-8"))
            eps = [TestEpisode.from_dict(e) for e in data["episodes"]]
            if data.get("seed_base") != config.episode_seed_base or len(eps) < config.episodes:
                raise EvalError(
                    f"{path} holds {len(eps)} episodes from seed base {data.get('seed_base')}; this run "
                    f"needs {config.episodes} from {config.episode_seed_base}: use another --out"
                )
            out[task] = eps[: config.episodes]
            continue
        if config.run.env == "rlbench" and config.test_set:
            eps = stored_rlbench_episodes(config.test_set, task, config.episodes)
        else:
            eps = draw_test_episodes(task, config.episodes, config.episode_seed_base, config.run.env)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".partial")
        payload = {
            "task": task,
            "seed_base": config.episode_seed_base,
            "episodes": [e.to_dict() for e in eps],
        }
        tmp.write_text(json.dumps(payload), encoding="utf-8")
        tmp.replace(path)  # whole or not at all
        out[task] = eps
    return out
