"""The named ablation grids of the paper, each a list of :class:`Method` built from one config.

=============  ==========================================================================
grid           methods
=============  ==========================================================================
components     bs (random demos), ddl (+ dynamic library), cdl (+ coverage library),
               sa-icl (+ skill labels). The recomposer has no prompt, so its grid stops
               at cdl: skill labels are what it recomposes, always.
demos          0, 5, 10, 15, 20 demos in the prompt (k_cov = min(3, n), k_sim = n - k_cov);
               0 is the zero-shot prompt (no demos; the recomposer then ranks nothing and
               takes pairs in library order).
coverage       k_cov = 0 .. 4 coverage demos, the total held at 20 (k_sim = 20 - k_cov).
encoder        the visual encoders (default: efficientnet-lite0, none; ``grid_values``
               takes others, e.g. ``dinov3:/models/dinov3``).
llm            the LLM backends, as LLMSpec strings ``backend[:model]`` (default: embedded).
=============  ==========================================================================
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

from dr_core.config import DRConfig
from dr_core.evaluation.exceptions import EvalError
from dr_core.predictors import Recomposer

GRIDS = ("components", "demos", "coverage", "encoder", "llm")
COMPONENTS = ("bs", "ddl", "cdl", "sa-icl")
SELECTION_OF = {"bs": "random", "ddl": "dynamic", "cdl": "dual", "sa-icl": "dual"}
DEFAULT_VALUES: dict[str, tuple[str, ...]] = {
    "components": COMPONENTS,
    "demos": ("0", "5", "10", "15", "20"),
    "coverage": ("0", "1", "2", "3", "4"),
    "encoder": ("efficientnet-lite0", "none"),
    "llm": ("embedded",),
}
RANDOM_SEED_BASE = 42  # X-ICM's random-demo seed for evaluation seed 0


@dataclass(frozen=True, kw_only=True)
class Method:
    """One column of a grid: a predictor with its settings."""

    name: str
    predictor: str  # "icl" or "recompose"
    ablation: str = "sa-icl"
    retrieval: Mapping[str, Any] = field(default_factory=dict)  # RetrievalConfig overrides
    encoder: str = "efficientnet-lite0"
    llm: Mapping[str, Any] = field(default_factory=lambda: {"backend": "embedded"})
    value: str = ""  # the grid value this method stands for (the x of an ablation curve)
    planner: str = ""  # "" : the run's planner; "expert": the oracle plan (a separate row)

    @property
    def oracle(self) -> bool:
        return self.planner == "expert"

    @property
    def uses_llm_for_actions(self) -> bool:
        return self.predictor == "icl"

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "predictor": self.predictor,
            "ablation": self.ablation,
            "retrieval": dict(self.retrieval),
            "encoder": self.encoder,
            "llm": dict(self.llm),
            "value": self.value,
            "planner": self.planner,
        }

    def dr_config(self, base: DRConfig) -> DRConfig:
        return base.with_overrides({"retrieval": dict(self.retrieval)}) if self.retrieval else base


def _int_value(grid: str, v: str, lo: int, hi: int) -> int:
    try:
        n = int(v)
    except ValueError:
        n = -1
    if not lo <= n <= hi:
        raise EvalError(f"grid {grid!r} takes integers {lo}..{hi}, got {v!r}")
    return n


def _llm_spec(text: str) -> dict[str, Any]:
    from dr_core.llm.registry import canonical_backend

    backend, _, model = text.partition(":")
    spec: dict[str, Any] = {"backend": canonical_backend(backend)}
    if model:
        spec["model"] = model
    return spec


def make_grid(config: Any) -> list[Method]:
    """The methods of ``config.grid`` (an :class:`EvalConfig`), in the paper's order."""
    grid, kind = config.grid, config.predictor
    if grid not in GRIDS:
        raise EvalError(f"unknown grid {grid!r}; valid: {', '.join(GRIDS)}")
    values = config.grid_values or DEFAULT_VALUES[grid]
    if grid == "components" and kind == "recompose" and not config.grid_values:
        values = COMPONENTS[:3]
    base = {
        "predictor": kind,
        "ablation": config.ablation,
        "encoder": config.encoder,
        "llm": dict(config.llm),
    }
    out: list[Method] = []
    for v in values:
        if grid == "components":
            if v not in COMPONENTS:
                raise EvalError(f"grid 'components' takes {', '.join(COMPONENTS)}, got {v!r}")
            m = Method(name=f"{kind}/{v}" if kind == "recompose" else v, value=v, **{**base, "ablation": v})
        elif grid == "demos":
            n = _int_value(grid, v, 0, 100)
            k_cov = min(3, n)
            m = Method(
                name=f"demos={n}", value=str(n), retrieval={"k_sim": n - k_cov, "k_cov": k_cov}, **base
            )
        elif grid == "coverage":
            n = _int_value(grid, v, 0, 20)
            m = Method(name=f"k_cov={n}", value=str(n), retrieval={"k_sim": 20 - n, "k_cov": n}, **base)
        elif grid == "encoder":
            m = Method(name=f"encoder={v}", value=v, **{**base, "encoder": v})
        else:
            m = Method(name=f"llm={v}", value=v, **{**base, "llm": _llm_spec(v)})
        out.append(m)
    if out and getattr(config, "planner", "llm") == "llm" and getattr(config, "oracle_row", False):
        if getattr(config, "env", "mujoco") == "mujoco":  # RLBench has no expert labels to plan with
            # The grid's last (fullest) method once more on the oracle plan: its own row, so
            # an LLM-planned number is never read against an oracle-planned one unawares.
            last = out[-1]
            out.append(replace(last, name=f"{last.name} (oracle plan)", planner="expert"))
    names = [m.name for m in out]
    if len(set(names)) != len(names):
        raise EvalError(f"grid values repeat: {', '.join(config.grid_values)}")
    return out


def build_predictor(
    method: Method, workspace: Any, planner: Any, seed: int, *, prompt_style: str | None = None
) -> Any:
    """The predictor of ``method`` for evaluation seed ``seed`` on ``workspace`` (a view whose
    DRConfig and backends are already the method's)."""
    from dr_core.predictors import ICLConfig

    random_seed = RANDOM_SEED_BASE + seed
    if method.predictor == "icl":
        # A seed changes what is random in a method: the baseline's demo draw and the LLM's
        # sampling (temperature 0.1), as in AGNOSTOS's three seeds.
        icl = ICLConfig(
            random_seed=random_seed,
            sampling_seed=seed,
            prompt_style=prompt_style,
        )
        # The random baseline (X-ICM's) has no planner: its demos and prompt ignore a plan.
        used = None if method.ablation == "bs" else planner
        return workspace.predictor("icl", ablation=method.ablation, planner=used, icl=icl)
    if method.predictor == "recompose":
        cfg = workspace.config.retrieval
        selection = SELECTION_OF.get(method.ablation, "dual")
        return Recomposer(
            workspace.skill_library(),
            planner,
            cfg,
            name=method.name,
            selection=selection,
            random_seed=random_seed,
        )
    raise EvalError(f"unknown predictor {method.predictor!r}; valid: icl, recompose")


def with_values(config: Any, values: tuple[str, ...]) -> Any:
    """``config`` with other grid values (a convenience for scripts)."""
    return replace(config, grid_values=values)
