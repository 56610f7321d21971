"""The named ablation grids of the paper, each a list of overrides of one run (an
:class:`EvalConfig`'s :attr:`~dr_core.evaluation.protocol.EvalConfig.run`).

=============  ==========================================================================
grid           methods
=============  ==========================================================================
components     bs (random demos), ddl (+ dynamic library), cdl (+ coverage library),
               sa-icl (+ skill labels). The recomposer has no prompt, so its grid stops
               at cdl: skill labels are what it recomposes, always. With the tuned embedded
               model, one more row: sa-icl on the untuned model.
demos          0, 5, 10, 15, 20 demos in the prompt (k_cov = min(3, n), k_sim = n - k_cov);
               0 is the zero-shot prompt (no demos; the recomposer then ranks nothing and
               takes pairs in library order).
coverage       k_cov = 0 .. 4 coverage demos, the total held at 20 (k_sim = 20 - k_cov).
kcov           k_cov = 0 .. 4 coverage demos beside the run's k_sim, held as it is (17 by
               default, ``--k-sim`` another): the paper's k_cov sweep.
encoder        the visual encoders (default: efficientnet-lite0, none; ``grid_values``
               takes others, e.g. ``dinov3:/models/dinov3``).
llm            the LLM backends, as LLMSpec strings ``backend[:model]`` (default: embedded).
=============  ==========================================================================
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from dr_core.evaluation.exceptions import EvalError
from dr_core.retrieve.selection import ABLATIONS
from dr_core.run_config import RunConfig, RunConfigError

GRIDS = ("components", "demos", "coverage", "kcov", "encoder", "llm")
COMPONENTS = tuple(ABLATIONS)  # the paper's component table, in its order
DEFAULT_VALUES: dict[str, tuple[str, ...]] = {
    "components": COMPONENTS,
    "demos": ("0", "5", "10", "15", "20"),
    "coverage": ("0", "1", "2", "3", "4"),
    "kcov": ("0", "1", "2", "3", "4"),
    "encoder": ("efficientnet-lite0", "none"),
    "llm": ("embedded",),
}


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


def _serves_tuned(llm: dict[str, Any]) -> bool:
    """Whether ``llm`` is the embedded model with a tuned adapter (the shipped one or a run's)."""
    from dr_core.llm.embedded import resolve_model
    from dr_core.llm.registry import canonical_backend

    if canonical_backend(str(llm.get("backend", "embedded"))) != "embedded":
        return False
    adapter, _ = resolve_model(llm.get("model"))
    return adapter is not None


def make_grid(config: Any) -> list[RunConfig]:
    """The runs of ``config.grid`` (an :class:`EvalConfig`), in the paper's order: each grid
    value is an override of ``config.run``."""
    grid, kind = config.grid, config.run.predictor.kind
    if grid not in GRIDS:
        raise EvalError(f"unknown grid {grid!r}; valid: {', '.join(GRIDS)}")
    values = config.grid_values or DEFAULT_VALUES[grid]
    if grid == "components" and kind == "recompose" and not config.grid_values:
        values = COMPONENTS[:3]
    base = config.run
    try:
        out = [_row(grid, kind, v, base) for v in values]
    except RunConfigError as e:
        raise EvalError(f"grid {grid!r}: {e}") from None
    untuned = []
    if grid == "components" and kind == "icl" and _serves_tuned(dict(base.llm)) and "sa-icl" in values:
        # The untuned embedded model as a row of its own, beside the tuned default.
        sa = next(m for m in out if m.predictor.ablation == "sa-icl")
        untuned = [replace(sa, name="sa-icl (untuned)", llm={**sa.llm, "model": "untuned"})]
    if out and base.planner == "llm" and getattr(config, "oracle_row", False):
        if base.env == "mujoco":  # RLBench has no expert labels to plan with
            # The grid's last (fullest) method once more on the oracle plan: its own row, so
            # an LLM-planned number is never read against an oracle-planned one unawares.
            last = out[-1]
            out.append(replace(last, name=f"{last.name} (oracle plan)", planner="expert"))
    out += untuned
    names = [m.name for m in out]
    if len(set(names)) != len(names):
        raise EvalError(f"grid values repeat: {', '.join(config.grid_values)}")
    return out


def _row(grid: str, kind: str, v: str, base: RunConfig) -> RunConfig:
    """The run of one grid value ``v``."""
    if grid == "components":
        if v not in COMPONENTS:
            raise EvalError(f"grid 'components' takes {', '.join(COMPONENTS)}, got {v!r}")
        name = f"{kind}/{v}" if kind == "recompose" else v
        return base.override(name=name, value=v, predictor={"ablation": v})
    if grid == "demos":
        n = _int_value(grid, v, 0, 100)
        k_cov = min(3, n)
        retrieval = {"k_sim": n - k_cov, "k_cov": k_cov}
        return base.override(name=f"demos={n}", value=str(n), predictor={"retrieval": retrieval})
    if grid == "coverage":
        n = _int_value(grid, v, 0, 20)
        retrieval = {"k_sim": 20 - n, "k_cov": n}
        return base.override(name=f"k_cov={n}", value=str(n), predictor={"retrieval": retrieval})
    if grid == "kcov":
        n = _int_value(grid, v, 0, 20)
        k_sim = base.predictor.retrieval.k_sim
        return base.override(
            name=f"k_cov={n}, k_sim={k_sim}", value=str(n), predictor={"retrieval": {"k_cov": n}}
        )
    if grid == "encoder":
        return base.override(name=f"encoder={v}", value=v, encoder=v)
    return base.override(name=f"llm={v}", value=v, llm=_llm_spec(v))
