"""The AGNOSTOS protocol shape: fixed test episodes per task, replayed from stored initial states.

A run evaluates every method of a grid on the same scenes: test episode ``i`` of a task is the
env reset with seed ``episode_seed_base + i``, and its initial state (``env.get_state()``) is
stored in the run directory once, then replayed with ``env.reset(state=...)``. Evaluation seeds
(3 by default, as in AGNOSTOS) repeat the whole set; a seed changes what is random in a method
(the random-demo baseline's draw and the LLM's sampling seed), never the scenes.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from dr_core.config import DRConfig
from dr_core.evaluation.exceptions import EvalError

PREDICTORS = ("icl", "recompose")
PLANNERS = ("llm", "expert")
EPISODE_SEED_BASE = 10_000  # far from the library builder's demo seeds, so no test scene is a demo's


def resolve_tasks(spec: str | Sequence[str]) -> tuple[str, ...]:
    """Task names from a split (seen, unseen, unseen_l1, unseen_l2, all) or a comma list."""
    from dr_core.envs import SPLITS, task_names
    from dr_core.envs.exceptions import UnknownTaskError

    items = [s.strip() for s in (spec.split(",") if isinstance(spec, str) else spec) if s.strip()]
    if not items:
        raise EvalError(f"no tasks given; give a split ({', '.join(SPLITS)}) or task names")
    out: list[str] = []
    for item in items:
        names = task_names(item) if item in SPLITS else [item]
        for name in names:
            try:
                from dr_core.envs import task_info

                task_info(name)
            except UnknownTaskError:
                raise EvalError(
                    f"unknown task or split {name!r}; splits: {', '.join(SPLITS)}; tasks: "
                    f"{', '.join(task_names('all'))}"
                ) from None
            if name not in out:
                out.append(name)
    return tuple(out)


def _positive(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise EvalError(f"{name} must be an integer >= 1, got {value!r}")


@dataclass(frozen=True, kw_only=True)
class EvalConfig:
    """Everything that defines a run's numbers (its hash names the run's results).

    ``llm`` holds :class:`dr_core.llm.LLMSpec` fields except recording, which the run directory
    owns. ``dr`` is a :meth:`DRConfig.to_dict`. ``grid_values`` overrides a grid's values.
    """

    library: str
    tasks: tuple[str, ...]
    seeds: int = 3
    episodes: int = 25
    max_steps: int | None = None  # None: each task's own limit (25, as AGNOSTOS)
    requery_every: int | None = None
    predictor: str = "icl"
    planner: str = "llm"
    grid: str = "components"
    grid_values: tuple[str, ...] = ()
    ablation: str = "sa-icl"  # the ICL ablation of grids that do not vary it
    encoder: str = "efficientnet-lite0"
    llm: Mapping[str, Any] = field(default_factory=lambda: {"backend": "embedded"})
    dr: Mapping[str, Any] = field(default_factory=lambda: DRConfig().to_dict())
    episode_seed_base: int = EPISODE_SEED_BASE

    def __post_init__(self) -> None:
        from dr_core.evaluation.grids import GRIDS
        from dr_core.predictors.icl import ABLATIONS

        object.__setattr__(self, "tasks", resolve_tasks(self.tasks))
        object.__setattr__(self, "grid_values", tuple(str(v) for v in self.grid_values))
        object.__setattr__(self, "llm", dict(self.llm))
        object.__setattr__(self, "dr", DRConfig.from_dict(self.dr).to_dict())  # validates
        _positive("seeds", self.seeds)
        _positive("episodes", self.episodes)
        if self.max_steps is not None:
            _positive("max_steps", self.max_steps)
        if self.requery_every is not None:
            _positive("requery_every", self.requery_every)
        if self.predictor not in PREDICTORS:
            raise EvalError(f"unknown predictor {self.predictor!r}; valid: {', '.join(PREDICTORS)}")
        if self.planner not in PLANNERS:
            raise EvalError(f"unknown planner {self.planner!r}; valid: {', '.join(PLANNERS)}")
        if self.grid not in GRIDS:
            raise EvalError(f"unknown grid {self.grid!r}; valid: {', '.join(GRIDS)}")
        if self.ablation not in ABLATIONS:
            raise EvalError(f"unknown ablation {self.ablation!r}; valid: {', '.join(ABLATIONS)}")
        if {"record_path", "record_mode"} & set(self.llm):
            raise EvalError("llm settings must not name record_path/record_mode: the run directory records")
        from dr_core.llm import LLMSpec

        spec = LLMSpec.from_dict(self.llm)  # validates the backend name and fields
        if spec.backend == "embedded":
            from dr_core.llm.embedded import resolve_runtime

            # The two runtimes give different replies: the run's hash must say which one ran.
            object.__setattr__(self, "llm", {**self.llm, "runtime": resolve_runtime(spec.runtime)})

    @property
    def dr_config(self) -> DRConfig:
        return DRConfig.from_dict(self.dr)

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["tasks"], d["grid_values"] = list(self.tasks), list(self.grid_values)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> EvalConfig:
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise EvalError(f"unknown eval settings {sorted(unknown)}; valid: {', '.join(sorted(known))}")
        kw = dict(d)
        for k in ("tasks", "grid_values"):
            if k in kw:
                kw[k] = tuple(kw[k])
        return cls(**kw)

    def config_hash(self) -> str:
        """A short hash of the settings that decide the numbers (the library by content path)."""
        text = json.dumps(self.to_dict(), sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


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


def draw_test_episodes(task: str, n: int, seed_base: int = EPISODE_SEED_BASE) -> list[TestEpisode]:
    """Reset ``task`` with seeds ``seed_base .. seed_base + n - 1`` and keep each initial state."""
    from dr_core.envs import make_env

    env = make_env(task, render=False)
    try:
        out = []
        for i in range(n):
            env.reset(seed=seed_base + i)
            state = env.get_state()
            out.append(
                TestEpisode(
                    task=task, index=i, env_seed=seed_base + i, variation=int(state["variation"]), state=state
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
        eps = draw_test_episodes(task, config.episodes, config.episode_seed_base)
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
