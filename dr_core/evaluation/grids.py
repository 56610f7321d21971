"""The named ablation grids of the paper, each a list of :class:`Method` built from one config.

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
encoder        the visual encoders (default: efficientnet-lite0, none; ``grid_values``
               takes others, e.g. ``dinov3:/models/dinov3``).
llm            the LLM backends, as LLMSpec strings ``backend[:model]`` (default: embedded).
=============  ==========================================================================
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from dr_core.evaluation.exceptions import EvalError
from dr_core.methods import ABLATIONS, Method, MethodError

GRIDS = ("components", "demos", "coverage", "encoder", "llm")
COMPONENTS = tuple(ABLATIONS)  # the paper's component table, in its order
DEFAULT_VALUES: dict[str, tuple[str, ...]] = {
    "components": COMPONENTS,
    "demos": ("0", "5", "10", "15", "20"),
    "coverage": ("0", "1", "2", "3", "4"),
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
        "planner": getattr(config, "planner", "llm"),
        "prompt_style": getattr(config, "prompt_style", None),
    }
    try:
        out = [_method(grid, kind, v, base) for v in values]
    except MethodError as e:
        raise EvalError(f"grid {grid!r}: {e}") from None
    untuned = []
    if grid == "components" and kind == "icl" and _serves_tuned(base["llm"]) and "sa-icl" in values:
        # The untuned embedded model as a row of its own, beside the tuned default.
        sa = next(m for m in out if m.ablation == "sa-icl")
        untuned = [replace(sa, name="sa-icl (untuned)", llm={**sa.llm, "model": "untuned"})]
    if out and base["planner"] == "llm" and getattr(config, "oracle_row", False):
        if getattr(config, "env", "mujoco") == "mujoco":  # RLBench has no expert labels to plan with
            # The grid's last (fullest) method once more on the oracle plan: its own row, so
            # an LLM-planned number is never read against an oracle-planned one unawares.
            last = out[-1]
            out.append(replace(last, name=f"{last.name} (oracle plan)", planner="expert"))
    out += untuned
    names = [m.name for m in out]
    if len(set(names)) != len(names):
        raise EvalError(f"grid values repeat: {', '.join(config.grid_values)}")
    return out


def _method(grid: str, kind: str, v: str, base: dict[str, Any]) -> Method:
    """The method of one grid value ``v``."""
    if grid == "components":
        if v not in COMPONENTS:
            raise EvalError(f"grid 'components' takes {', '.join(COMPONENTS)}, got {v!r}")
        return Method(name=f"{kind}/{v}" if kind == "recompose" else v, value=v, **{**base, "ablation": v})
    if grid == "demos":
        n = _int_value(grid, v, 0, 100)
        k_cov = min(3, n)
        return Method(name=f"demos={n}", value=str(n), retrieval={"k_sim": n - k_cov, "k_cov": k_cov}, **base)
    if grid == "coverage":
        n = _int_value(grid, v, 0, 20)
        return Method(name=f"k_cov={n}", value=str(n), retrieval={"k_sim": 20 - n, "k_cov": n}, **base)
    if grid == "encoder":
        return Method(name=f"encoder={v}", value=v, **{**base, "encoder": v})
    return Method(name=f"llm={v}", value=v, **{**base, "llm": _llm_spec(v)})
