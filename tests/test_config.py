"""The typed config: the paper's defaults, TOML and CLI flags."""

from __future__ import annotations

import argparse

import pytest

from dr_core.config import CodecConfig, DRConfig, RetrievalConfig
from dr_core.exceptions import ConfigError


def test_paper_defaults():
    c = DRConfig()
    r = c.retrieval
    assert (r.alpha, r.lam, r.beta, r.gamma, r.k_sim, r.k_cov, r.gap_only) == (
        0.5,
        0.7,
        0.5,
        0.03,
        17,
        3,
        True,
    )
    assert (c.codec.voxels, c.codec.rot_step_deg) == (100, 5.0)
    assert c.codec.bounds_min == (-0.3, -0.5, 0.6) and c.codec.bounds_max == (0.7, 0.5, 1.6)


def test_toml_round_trip(tmp_path):
    cfg = DRConfig(retrieval=RetrievalConfig(alpha=0.3, k_sim=10), codec=CodecConfig(voxels=50))
    path = tmp_path / "c.toml"
    path.write_text(cfg.to_toml())
    assert DRConfig.from_toml(path) == cfg
    path.write_text("[retrieval]\nk_cov = 1\n")
    loaded = DRConfig.from_toml(path)
    assert loaded.retrieval.k_cov == 1 and loaded.retrieval.k_sim == 17


@pytest.mark.parametrize(
    "toml, needle",
    [
        ("[retrieval]\nalpha = 2.0\n", "alpha must be a number in [0, 1], got 2.0"),
        ("[retrieval]\nk_sim = -1\n", "k_sim must be an integer >= 0"),
        ("[retrieval]\nalfa = 0.1\n", "unknown key(s) ['alfa'] in [retrieval]; valid keys: alpha, beta"),
        ("[retrival]\nalpha = 0.1\n", "valid sections: retrieval, codec"),
        ("[codec]\nbounds_min = [1, 1, 1]\n", "bounds_max must exceed bounds_min"),
        ("[codec]\nrot_step_deg = 7\n", "divide 360"),
        ("retrieval = 3\n", "must be a table"),
        ("[retrieval\n", "not valid TOML"),
    ],
)
def test_bad_config_names_what_is_valid(tmp_path, toml, needle):
    path = tmp_path / "c.toml"
    path.write_text(toml)
    with pytest.raises(ConfigError) as e:
        DRConfig.from_toml(path)
    assert needle in str(e.value)


def test_cli_flags_override_the_file(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[retrieval]\nalpha = 0.2\nk_sim = 5\n")
    parser = argparse.ArgumentParser()
    DRConfig.add_cli_arguments(parser)
    args = parser.parse_args(
        ["--config", str(path), "--k-sim", "9", "--no-gap-only", "--bounds-min", "-1", "-1", "0"]
    )
    cfg = DRConfig.from_cli(args)
    assert cfg.retrieval.alpha == 0.2 and cfg.retrieval.k_sim == 9 and cfg.retrieval.gap_only is False
    assert cfg.codec.bounds_min == (-1.0, -1.0, 0.0)
    assert DRConfig.from_cli(parser.parse_args([])) == DRConfig()


def test_rotation_rounding_is_a_codec_setting_with_a_cli_flag():
    import argparse

    from dr_core.config import DRConfig

    p = argparse.ArgumentParser()
    DRConfig.add_cli_arguments(p)
    assert "X-ICM" in p.format_help() and "appendix" in p.format_help()
    cfg = DRConfig.from_cli(p.parse_args(["--rotation-rounding", "round"]))
    assert cfg.codec.rotation_rounding == "round"
    assert cfg.codec.make_codec().rotation_rounding == "round"
    with pytest.raises(SystemExit):
        p.parse_args(["--rotation-rounding", "ceil"])
    with pytest.raises(Exception, match="floor, round"):
        DRConfig.from_dict({"codec": {"rotation_rounding": "ceil"}})
