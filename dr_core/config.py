"""One typed configuration with the paper's hyperparameters as defaults.

Loads from a TOML file whose tables mirror the dataclasses::

    [retrieval]
    alpha = 0.5      # visual weight in the fused score
    k_sim = 17

    [codec]
    voxels = 100
    bounds_min = [-0.3, -0.5, 0.6]

and from CLI flags (``--alpha 0.3 --k-sim 10 ...``) that override the file.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import numbers
import reprlib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import tomli_w

from dr_core.actions import (
    RLBENCH_BOUNDS_MAX,
    RLBENCH_BOUNDS_MIN,
    ROTATION_ROUNDING_HELP,
    ROTATION_ROUNDINGS,
    ActionCodec,
)
from dr_core.exceptions import ConfigError
from dr_core.tomlio import read_toml

MAX_VOXELS = 10_000  # bins per axis; the paper uses 100
MAX_DEMOS = 1000  # k_sim, k_cov: demos in one prompt; the paper uses 17 + 3
MAX_BETA = 10.0  # IDF power; the paper uses 0.5
MAX_GAMMA = 10.0  # coverage length penalty per skill; the paper uses 0.03


class _Brief(reprlib.Repr):
    """A short repr of any value a config file or a caller may hold: huge integers (whose repr
    raises past 4300 digits) and deep nesting (whose repr recurses) included."""

    def __init__(self) -> None:
        super().__init__()
        self.maxlevel, self.maxlist, self.maxtuple, self.maxdict = 3, 6, 6, 6
        self.maxstring = self.maxother = self.maxlong = 60

    def repr_int(self, x: int, level: int) -> str:
        bits = x.bit_length()
        if bits > 192:
            return f"{'-' if x < 0 else ''}<an integer of about {int(bits * 0.30103) + 1} digits>"
        return super().repr_int(x, level)


def shown(value: Any) -> str:
    """``value`` as a message may quote it: short, and with its kind when a bool or text."""
    text = _Brief().repr(value)
    if isinstance(value, bool):
        return f"{text} (a boolean)"
    if isinstance(value, str):
        return f"{text} (text)"
    return text


def _is_number(v: Any) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def _finite_in(v: Any, lo: float, hi: float) -> bool:
    """``v`` is a number (not a bool) in [lo, hi]; never converts a huge int to a float."""
    if not _is_number(v):
        return False
    if isinstance(v, numbers.Integral):
        return lo <= v <= hi
    return math.isfinite(v) and lo <= v <= hi


def check_real(name: str, value: Any, lo: float, hi: float, default: float) -> float:
    """``value`` as a float when it is a finite number in [lo, hi]; else :class:`ConfigError`
    naming ``name``, the range and the default."""
    if not _finite_in(value, lo, hi):
        raise ConfigError(
            f"{name} must be a number in [{lo:g}, {hi:g}], got {shown(value)}; the default is {default:g}"
        )
    return float(value)


def check_int(name: str, value: Any, lo: int, hi: int, default: int) -> int:
    """``value`` when it is an integer (not a bool) in lo..hi; else :class:`ConfigError`."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not lo <= value <= hi:
        raise ConfigError(
            f"{name} must be an integer >= {lo} and <= {hi}, got {shown(value)}; the default is {default}"
        )
    return int(value)


def check_bool(name: str, value: Any, default: bool) -> bool:
    """``value`` when it is true or false (not 0/1, not text); else :class:`ConfigError`."""
    if not isinstance(value, bool):
        raise ConfigError(
            f"{name} must be true or false, got {shown(value)}; the default is {str(default).lower()}"
        )
    return value


def check_codec_values(*, voxels: Any, rot_step_deg: Any, bounds_min: Any, bounds_max: Any) -> None:
    """Check the action format's values before any arithmetic on them (a config file, CLI
    flags or stored library metadata may hold anything); raises :class:`ConfigError`."""
    if isinstance(voxels, float) and math.isfinite(voxels) and voxels.is_integer():
        voxels = int(voxels)
    if not (isinstance(voxels, int) and not isinstance(voxels, bool) and 1 <= voxels <= MAX_VOXELS):
        raise ConfigError(
            f"voxels must be an integer in 1..{MAX_VOXELS} (the paper uses 100), got {shown(voxels)}"
        )
    if not _finite_in(rot_step_deg, 0.01, 360):
        raise ConfigError(
            f"rot_step_deg must be a number of degrees in [0.01, 360] dividing 360 (the paper "
            f"uses 5), got {shown(rot_step_deg)}"
        )
    for name, b in (("bounds_min", bounds_min), ("bounds_max", bounds_max)):
        if not (isinstance(b, list | tuple) and len(b) == 3 and all(_finite_in(v, -1e6, 1e6) for v in b)):
            raise ConfigError(
                f"{name} must be 3 finite numbers in metres (x, y, z), each within +-1e6, e.g. "
                f"[-0.3, -0.5, 0.6], got {shown(b)}"
            )
    if not all(hi > lo for lo, hi in zip(bounds_min, bounds_max, strict=True)):
        raise ConfigError(
            "bounds_max must exceed bounds_min on every axis, got "
            f"min={list(bounds_min)} max={list(bounds_max)}"
        )


@dataclass(frozen=True, kw_only=True)
class RetrievalConfig:
    """Dual-library retrieval (paper, Implementation Details: lambda, alpha, beta, gamma)."""

    alpha: float = 0.5  # s = alpha * s_vis_norm + (1 - alpha) * s_plan
    lam: float = 0.7  # s_plan = lam * J(verbs) + (1 - lam) * J(verb bigrams)
    beta: float = 0.5  # IDF weight w_t = (log((N+1)/(df_t+1)) + 1) ** beta
    gamma: float = 0.03  # coverage length penalty: Score / (1 + gamma * |S_d|)
    k_sim: int = 17  # demos from the dynamic library
    k_cov: int = 3  # demos from the coverage-aware library
    gap_only: bool = True  # coverage Score counts only gap tokens (see retrieval.coverage)

    def __post_init__(self) -> None:
        # A bool is an int in Python: ``alpha = true`` must not pass as 1.
        d = {f.name: f.default for f in fields(self)}
        checked = {
            "alpha": check_real("[retrieval] alpha", self.alpha, 0.0, 1.0, d["alpha"]),
            "lam": check_real("[retrieval] lam", self.lam, 0.0, 1.0, d["lam"]),
            "beta": check_real("[retrieval] beta", self.beta, 0.0, MAX_BETA, d["beta"]),
            "gamma": check_real("[retrieval] gamma", self.gamma, 0.0, MAX_GAMMA, d["gamma"]),
            "k_sim": check_int("[retrieval] k_sim", self.k_sim, 0, MAX_DEMOS, d["k_sim"]),
            "k_cov": check_int("[retrieval] k_cov", self.k_cov, 0, MAX_DEMOS, d["k_cov"]),
            "gap_only": check_bool("[retrieval] gap_only", self.gap_only, d["gap_only"]),
        }
        for name, value in checked.items():
            object.__setattr__(self, name, value)


@dataclass(frozen=True, kw_only=True)
class CodecConfig:
    """The discrete action format (paper appendix): V voxels per axis, Delta-degree bins."""

    voxels: int = 100
    rot_step_deg: float = 5.0
    bounds_min: tuple[float, float, float] = RLBENCH_BOUNDS_MIN
    bounds_max: tuple[float, float, float] = RLBENCH_BOUNDS_MAX
    rotation_rounding: str = "floor"  # floor: the paper's appendix; round: X-ICM's code

    def __post_init__(self) -> None:
        if not (isinstance(self.rotation_rounding, str) and self.rotation_rounding in ROTATION_ROUNDINGS):
            raise ConfigError(
                f"[codec] rotation_rounding must be one of {', '.join(ROTATION_ROUNDINGS)}, "
                f"got {shown(self.rotation_rounding)}"
            )
        check_codec_values(
            voxels=self.voxels,
            rot_step_deg=self.rot_step_deg,
            bounds_min=self.bounds_min,
            bounds_max=self.bounds_max,
        )
        object.__setattr__(self, "voxels", int(self.voxels))
        object.__setattr__(self, "bounds_min", tuple(float(v) for v in self.bounds_min))
        object.__setattr__(self, "bounds_max", tuple(float(v) for v in self.bounds_max))
        self.make_codec()  # validates everything the codec checks

    def make_codec(self) -> ActionCodec:
        return ActionCodec(
            self.bounds_min, self.bounds_max, self.voxels, self.rot_step_deg, self.rotation_rounding
        )


@dataclass(frozen=True, kw_only=True)
class DRConfig:
    """The whole engine's configuration."""

    retrieval: RetrievalConfig = field(default_factory=RetrievalConfig)
    codec: CodecConfig = field(default_factory=CodecConfig)

    # -- dict / TOML ------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {
            f.name: {
                k: list(v) if isinstance(v, tuple) else v
                for k, v in dataclasses.asdict(getattr(self, f.name)).items()
            }
            for f in fields(self)
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> DRConfig:
        sections = {f.name: f for f in fields(cls)}
        if not isinstance(data, Mapping) or not all(isinstance(k, str) for k in data):
            raise ConfigError(
                f"a config must be a table of sections ({', '.join(sections)}), got {type(data).__name__}"
            )
        unknown = set(data) - set(sections)
        if unknown:
            raise ConfigError(
                f"unknown config section(s) {shown(sorted(unknown))}; valid sections: {', '.join(sections)}"
            )
        kwargs = {}
        for name, value in data.items():
            section_type = _section_type(name)
            if not isinstance(value, Mapping):
                raise ConfigError(
                    f"config section [{name}] must be a table of keys "
                    f"({', '.join(sorted(f.name for f in fields(section_type)))}), got {shown(value)}"
                )
            valid = {f.name for f in fields(section_type)}
            if not all(isinstance(k, str) for k in value):
                raise ConfigError(f"keys of [{name}] must be names; valid keys: {', '.join(sorted(valid))}")
            bad = set(value) - valid
            if bad:
                raise ConfigError(
                    f"unknown key(s) {shown(sorted(bad))} in [{name}]; valid keys: {', '.join(sorted(valid))}"
                )
            try:
                kwargs[name] = section_type(**value)
            except TypeError as e:
                raise ConfigError(f"bad value in [{name}]: {e}") from None
        return cls(**kwargs)

    @classmethod
    def from_toml(cls, path: str | Path) -> DRConfig:
        """The config of a TOML file; anything wrong with the file or a value in it raises
        :class:`ConfigError` naming the file and what is wrong."""
        data = read_toml(path, "config", ConfigError)
        try:
            return cls.from_dict(data)
        except ConfigError as e:
            raise ConfigError(f"config file {path}: {e}") from None

    def to_toml(self) -> str:
        return tomli_w.dumps(self.to_dict())

    # -- CLI ----------------------------------------------------------------------------------
    @staticmethod
    def add_cli_arguments(parser: argparse.ArgumentParser) -> None:
        """Add ``--config FILE`` and one flag per hyperparameter (default: keep the file's value)."""
        g = parser.add_argument_group("configuration (defaults: the paper's values)")
        g.add_argument("--config", type=Path, help="TOML file with [retrieval] and [codec] tables")
        for section in (RetrievalConfig, CodecConfig):
            defaults = section()
            for f in fields(section):
                flag = "--" + f.name.replace("_", "-")
                default = getattr(defaults, f.name)
                dest = f"cfg__{_section_name(section)}__{f.name}"
                if isinstance(default, bool):
                    g.add_argument(
                        flag,
                        dest=dest,
                        default=None,
                        action=argparse.BooleanOptionalAction,
                        help=f"(default {default})",
                    )
                elif f.name == "rotation_rounding":
                    g.add_argument(
                        flag,
                        dest=dest,
                        default=None,
                        choices=ROTATION_ROUNDINGS,
                        help=f"{ROTATION_ROUNDING_HELP} (default {default})",
                    )
                elif isinstance(default, tuple):
                    g.add_argument(
                        flag,
                        dest=dest,
                        type=float,
                        nargs=3,
                        metavar=("X", "Y", "Z"),
                        default=None,
                        help=f"(default {list(default)})",
                    )
                else:
                    g.add_argument(
                        flag,
                        dest=dest,
                        type=type(default),
                        default=None,
                        metavar=f.name.upper(),
                        help=f"(default {default})",
                    )

    @classmethod
    def from_cli(cls, args: argparse.Namespace) -> DRConfig:
        """The ``--config`` file (or the defaults), overridden by any flag that was given."""
        cfg = cls.from_toml(args.config) if getattr(args, "config", None) else cls()
        overrides: dict[str, dict[str, Any]] = {}
        for key, value in vars(args).items():
            if key.startswith("cfg__") and value is not None:
                _, section, name = key.split("__")
                overrides.setdefault(section, {})[name] = value
        return cfg.with_overrides(overrides)

    def with_overrides(self, overrides: Mapping[str, Mapping[str, Any]]) -> DRConfig:
        merged = self.to_dict()
        for section, values in overrides.items():
            merged.setdefault(section, {}).update(values)
        return type(self).from_dict(merged)

    def replace(self, **sections: Any) -> DRConfig:
        return replace(self, **sections)


def _section_type(name: str) -> type:
    return {f.name: f.default_factory for f in fields(DRConfig)}[name]  # type: ignore[return-value]


def _section_name(section: type) -> str:
    return {f.default_factory: f.name for f in fields(DRConfig)}[section]  # type: ignore[index]
