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


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def check_codec_values(*, voxels: Any, rot_step_deg: Any, bounds_min: Any, bounds_max: Any) -> None:
    """Check the action format's values before any arithmetic on them (a config file, CLI
    flags or stored library metadata may hold anything); raises :class:`ConfigError`."""
    if isinstance(voxels, float) and math.isfinite(voxels) and voxels.is_integer():
        voxels = int(voxels)
    if not (isinstance(voxels, int) and not isinstance(voxels, bool) and 1 <= voxels <= MAX_VOXELS):
        raise ConfigError(
            f"voxels must be an integer in 1..{MAX_VOXELS} (the paper uses 100), got {voxels!r:.60}"
        )
    if not (_is_number(rot_step_deg) and math.isfinite(rot_step_deg) and 0.01 <= rot_step_deg <= 360):
        raise ConfigError(
            f"rot_step_deg must be a number of degrees in [0.01, 360] dividing 360 (the paper "
            f"uses 5), got {rot_step_deg!r:.60}"
        )
    for name, b in (("bounds_min", bounds_min), ("bounds_max", bounds_max)):
        if not (
            isinstance(b, list | tuple)
            and len(b) == 3
            and all(_is_number(v) and math.isfinite(v) and abs(v) <= 1e6 for v in b)
        ):
            raise ConfigError(
                f"{name} must be 3 finite numbers in metres (x, y, z), e.g. [-0.3, -0.5, 0.6], got {b!r:.80}"
            )
    if not all(hi > lo for lo, hi in zip(bounds_min, bounds_max, strict=True)):
        raise ConfigError(
            "bounds_max must exceed bounds_min on every axis, got "
            f"min={list(bounds_min)} max={list(bounds_max)}"
        )


def _check_unit(name: str, value: float) -> None:
    if not (isinstance(value, int | float) and 0.0 <= value <= 1.0):
        raise ConfigError(f"{name} must be a number in [0, 1], got {value!r}")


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
        _check_unit("alpha", self.alpha)
        _check_unit("lam", self.lam)
        if not (isinstance(self.beta, int | float) and math.isfinite(self.beta) and self.beta >= 0):
            raise ConfigError(f"beta must be a finite number >= 0, got {self.beta!r}")
        if not (isinstance(self.gamma, int | float) and math.isfinite(self.gamma) and self.gamma >= 0):
            raise ConfigError(f"gamma must be a finite number >= 0, got {self.gamma!r}")
        for name in ("k_sim", "k_cov"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ConfigError(f"{name} must be an integer >= 0, got {v!r}")


@dataclass(frozen=True, kw_only=True)
class CodecConfig:
    """The discrete action format (paper appendix): V voxels per axis, Delta-degree bins."""

    voxels: int = 100
    rot_step_deg: float = 5.0
    bounds_min: tuple[float, float, float] = RLBENCH_BOUNDS_MIN
    bounds_max: tuple[float, float, float] = RLBENCH_BOUNDS_MAX
    rotation_rounding: str = "floor"  # floor: the paper's appendix; round: X-ICM's code

    def __post_init__(self) -> None:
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
                f"unknown config section(s) {sorted(unknown)}; valid sections: {', '.join(sections)}"
            )
        kwargs = {}
        for name, value in data.items():
            section_type = _section_type(name)
            if not isinstance(value, Mapping):
                raise ConfigError(f"config section [{name}] must be a table, got {value!r}")
            valid = {f.name for f in fields(section_type)}
            if not all(isinstance(k, str) for k in value):
                raise ConfigError(f"keys of [{name}] must be names; valid keys: {', '.join(sorted(valid))}")
            bad = set(value) - valid
            if bad:
                raise ConfigError(
                    f"unknown key(s) {sorted(bad)} in [{name}]; valid keys: {', '.join(sorted(valid))}"
                )
            try:
                kwargs[name] = section_type(**value)
            except TypeError as e:
                raise ConfigError(f"bad value in [{name}]: {e}") from None
        return cls(**kwargs)

    @classmethod
    def from_toml(cls, path: str | Path) -> DRConfig:
        path = Path(path)
        if path.is_dir():
            raise ConfigError(
                f"the config path {path} is a folder; give a TOML file with [retrieval] and [codec] tables"
            )
        try:
            return cls.from_dict(read_toml(path, "config", ConfigError))
        except OSError as e:
            raise ConfigError(f"cannot read the config file {path}: {e.strerror or e}") from None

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
