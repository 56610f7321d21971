"""One typed declaration of a run: which env and library, which planner, which predictor with
which ablation, prompt and retrieval, which LLM, encoder and codec rounding.

:class:`RunConfig` is what ``dr`` (every subcommand), ``app.py``, the dashboard's Settings,
``dr eval``'s grids and ``dr train-embedded`` parse their choices into, and what
:func:`dr_core.methods.build` builds an episode from. A grid is a list of overrides of one
``RunConfig`` (:meth:`RunConfig.override`); the embedded profile is the named preset
:data:`PRESETS` ``["embedded"]``.

    cfg = RunConfig.preset("paper").override(predictor={"ablation": "cdl"}, encoder="none")
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any

from dr_core.actions import ROTATION_ROUNDINGS
from dr_core.config import CodecConfig, DRConfig, RetrievalConfig
from dr_core.exceptions import ConfigError
from dr_core.recompose.prompting import PROMPT_STYLES
from dr_core.retrieve.selection import ABLATIONS

PREDICTORS = ("icl", "recompose")  # the skill-augmented ICL predictor, the retargeting baseline
PLANNERS = ("llm", "expert")  # the planning agent on the LLM, or the oracle plan
ENVS = ("mujoco", "rlbench")


class RunConfigError(ConfigError):
    """A run is misspelt: an unknown predictor, ablation, planner, env or setting."""


def _choice(what: str, value: Any, valid: tuple[str, ...]) -> None:
    if value not in valid:
        raise RunConfigError(f"unknown {what} {value!r}; valid: {', '.join(valid)}")


def _known(what: str, d: Mapping[str, Any], cls: type) -> None:
    if not isinstance(d, Mapping):
        raise RunConfigError(f"{what} is a mapping of settings, got {type(d).__name__}")
    valid = [f.name for f in fields(cls)]
    unknown = sorted(set(d) - set(valid))
    if unknown:
        raise RunConfigError(f"unknown {what} settings {unknown}; valid: {', '.join(valid)}")


@dataclass(frozen=True, kw_only=True)
class PredictorConfig:
    """The predictor: ``kind`` (``icl``: the paper's skill-augmented ICL; ``recompose``: the
    LLM-free retargeting baseline), its ``ablation`` (a row of the component table,
    :data:`dr_core.retrieve.selection.ABLATIONS`), the prompt style (None: the ablation's,
    skill_augmented for sa-icl and X-ICM's otherwise) and the retrieval hyperparameters."""

    kind: str = "icl"
    ablation: str = "sa-icl"
    prompt_style: str | None = None
    retrieval: RetrievalConfig = field(default_factory=RetrievalConfig)

    def __post_init__(self) -> None:
        _choice("predictor", self.kind, PREDICTORS)
        object.__setattr__(self, "ablation", str(self.ablation).strip().lower())
        _choice("ablation", self.ablation, tuple(ABLATIONS))
        if self.prompt_style is not None:
            _choice("prompt style", self.prompt_style, PROMPT_STYLES)
        if isinstance(self.retrieval, Mapping):
            object.__setattr__(self, "retrieval", _retrieval(self.retrieval))
        if not isinstance(self.retrieval, RetrievalConfig):
            raise RunConfigError(f"retrieval is a RetrievalConfig or a mapping, got {self.retrieval!r}")

    @property
    def selection(self) -> str:
        """How the ablation chooses demos: random, dynamic or dual."""
        return ABLATIONS[self.ablation].selection

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "ablation": self.ablation,
            "prompt_style": self.prompt_style,
            "retrieval": DRConfig(retrieval=self.retrieval).to_dict()["retrieval"],
        }


def _retrieval(d: Mapping[str, Any], base: RetrievalConfig | None = None) -> RetrievalConfig:
    _known("retrieval", d, RetrievalConfig)
    return DRConfig(retrieval=base or RetrievalConfig()).with_overrides({"retrieval": dict(d)}).retrieval


@dataclass(frozen=True, kw_only=True)
class RunConfig:
    """Everything that decides what a run does. ``library`` is a library folder ("" where a
    front end has loaded one); ``llm`` takes the fields of :class:`dr_core.llm.LLMSpec`;
    ``encoder`` names a visual encoder ("none": retrieve by plan similarity alone); ``codec``
    bins the library's own grid (its rotation rounding applies; the grid is the library's).

    ``name`` labels the run in reports ("": the registry's spelling, e.g. ``sa-icl``,
    ``recompose/cdl``); ``value`` is the grid value it stands for (the x of an ablation curve).
    """

    env: str = "mujoco"
    library: str = ""
    planner: str = "llm"
    predictor: PredictorConfig = field(default_factory=PredictorConfig)
    llm: Mapping[str, Any] = field(default_factory=lambda: {"backend": "embedded"})
    encoder: str = "efficientnet-lite0"
    codec: CodecConfig = field(default_factory=CodecConfig)
    name: str = ""
    value: str = ""

    def __post_init__(self) -> None:
        _choice("env", self.env, ENVS)
        _choice("planner", self.planner, PLANNERS)
        if isinstance(self.predictor, Mapping):
            _known("predictor", self.predictor, PredictorConfig)
            object.__setattr__(self, "predictor", PredictorConfig(**dict(self.predictor)))
        if isinstance(self.codec, Mapping):
            _known("codec", self.codec, CodecConfig)
            codec = DRConfig().with_overrides({"codec": dict(self.codec)}).codec
            object.__setattr__(self, "codec", codec)
        _choice("rotation rounding", self.codec.rotation_rounding, ROTATION_ROUNDINGS)
        if not isinstance(self.encoder, str) or not self.encoder:
            raise RunConfigError(
                f"encoder must be a name (e.g. efficientnet-lite0, none), got {self.encoder!r}"
            )
        from dr_core.llm import LLMSpec

        LLMSpec.from_dict(self.llm)  # validates the backend and its fields
        object.__setattr__(self, "llm", dict(self.llm))
        object.__setattr__(self, "library", str(self.library))
        if not self.name:
            p = self.predictor
            default = p.ablation if p.kind == "icl" else "recompose"
            if p.kind == "recompose" and p.ablation != "sa-icl":
                default = f"recompose/{p.ablation}"
            object.__setattr__(self, "name", default)

    # -- reading ---------------------------------------------------------------------------
    @property
    def oracle(self) -> bool:
        """Planned by the oracle (the expert's labels), which no real planner has."""
        return self.planner == "expert"

    @property
    def uses_llm_for_actions(self) -> bool:
        return self.predictor.kind == "icl"

    @property
    def description(self) -> str:
        a = ABLATIONS[self.predictor.ablation]
        if self.predictor.kind == "recompose":
            return f"LLM-free recomposer (demo selection as {a.paper_name})"
        return f"{a.paper_name}: {a.description}"

    @property
    def dr_config(self) -> DRConfig:
        """The paper's hyperparameters of this run (the sections of a ``--config`` TOML)."""
        return DRConfig(retrieval=self.predictor.retrieval, codec=self.codec)

    # -- changing --------------------------------------------------------------------------
    def override(self, **changes: Any) -> RunConfig:
        """A copy with ``changes``: top-level fields, and for ``predictor`` / ``codec`` a
        mapping of the fields to change (``predictor={"retrieval": {"k_cov": 0}}``). A name
        derived from the old predictor is derived anew."""
        _known("run", changes, RunConfig)
        kw: dict[str, Any] = dict(changes)
        if isinstance(kw.get("predictor"), Mapping):
            p = dict(kw["predictor"])
            _known("predictor", p, PredictorConfig)
            if isinstance(p.get("retrieval"), Mapping):
                p["retrieval"] = _retrieval(p["retrieval"], self.predictor.retrieval)
            kw["predictor"] = replace(self.predictor, **p)
        if isinstance(kw.get("codec"), Mapping):
            _known("codec", kw["codec"], CodecConfig)
            kw["codec"] = self.dr_config.with_overrides({"codec": dict(kw["codec"])}).codec
        if "name" not in kw and self.name == RunConfig(predictor=self.predictor).name:
            kw["name"] = ""
        return replace(self, **kw)

    def with_dr_config(self, dr: DRConfig) -> RunConfig:
        """This run with a ``--config`` file's hyperparameters (retrieval and codec)."""
        return replace(self, predictor=replace(self.predictor, retrieval=dr.retrieval), codec=dr.codec)

    # -- serialising -----------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {
            "env": self.env,
            "library": self.library,
            "planner": self.planner,
            "predictor": self.predictor.to_dict(),
            "llm": dict(self.llm),
            "encoder": self.encoder,
            "codec": DRConfig(codec=self.codec).to_dict()["codec"],
            "name": self.name,
            "value": self.value,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> RunConfig:
        _known("run", d, cls)
        try:
            return cls(**dict(d))
        except TypeError as e:  # a wrongly typed value the checks above did not name
            raise RunConfigError(f"bad run settings: {e}") from None

    @classmethod
    def preset(cls, name: str) -> RunConfig:
        """A named preset (:data:`PRESETS`)."""
        _choice("preset", name, tuple(PRESETS))
        return PRESETS[name]


# The embedded SmolLM2 (135M, CPU) reads a compact prompt: the relative style (positions as
# offsets from each skill's object, recompose/prompting/relative.py), which its adapters are
# trained on (dr train-embedded); and 3 + 1 demos rather than the paper's 17 + 3, whose prompt
# is about five times longer than a 135M model can use on a CPU.
PRESETS: dict[str, RunConfig] = {
    "paper": RunConfig(),
    "embedded": RunConfig(
        predictor=PredictorConfig(prompt_style="relative", retrieval=RetrievalConfig(k_sim=3, k_cov=1))
    ),
}
