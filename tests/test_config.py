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
        ("[retrieval]\nk_sim = -1\n", "k_sim must be an integer >= 0 and <= 1000"),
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


HUGE_DECIMAL = "1" * 5000  # past Python's 4300-digit limit of int(str)
HUGE_HEX = "0x" + "f" * 5000  # hex is not limited: a 20,000-bit integer
DEEP_ARRAY = "[" * 3000 + "1" + "]" * 3000
DEEP_TABLE = "{a = " * 3000 + "1" + "}" * 3000


@pytest.mark.parametrize(
    "toml, needle",
    [
        ("[retrieval]\nalpha = true\n", "[retrieval] alpha must be a number in [0, 1], got True (a boolean)"),
        ("[retrieval]\nlam = false\n", "[retrieval] lam must be a number in [0, 1], got False (a boolean)"),
        ("[retrieval]\ngamma = false\n", "[retrieval] gamma must be a number in [0, 10], got False"),
        ("[retrieval]\nbeta = true\n", "[retrieval] beta must be a number in [0, 10], got True"),
        ("[retrieval]\ngamma = inf\n", "gamma must be a number in [0, 10], got inf"),
        ("[retrieval]\ngamma = 1e400\n", "gamma must be a number in [0, 10], got inf"),
        ("[retrieval]\nbeta = nan\n", "beta must be a number in [0, 10], got nan"),
        ("[retrieval]\nalpha = -0.1\n", "alpha must be a number in [0, 1], got -0.1"),
        ("[retrieval]\nalpha = '0.5'\n", "alpha must be a number in [0, 1], got '0.5' (text)"),
        ("[retrieval]\nalpha = [0.5]\n", "alpha must be a number in [0, 1], got [0.5]"),
        (f"[retrieval]\nalpha = {HUGE_HEX}\n", "alpha must be a number in [0, 1], got <an integer of about"),
        (
            "[retrieval]\nk_cov = 9223372036854775807\n",
            "[retrieval] k_cov must be an integer >= 0 and <= 1000",
        ),
        ("[retrieval]\nk_sim = true\n", "k_sim must be an integer >= 0 and <= 1000, got True (a boolean)"),
        ("[retrieval]\nk_sim = 2.5\n", "k_sim must be an integer >= 0 and <= 1000, got 2.5"),
        (f"[retrieval]\nk_cov = {HUGE_HEX}\n", "k_cov must be an integer >= 0 and <= 1000, got <an integer"),
        ('[retrieval]\ngap_only = "true"\n', "[retrieval] gap_only must be true or false, got 'true' (text)"),
        ("[retrieval]\ngap_only = -inf\n", "gap_only must be true or false, got -inf"),
        ("[retrieval]\ngap_only = 1\n", "gap_only must be true or false, got 1"),
        ("[codec]\nvoxels = true\n", "voxels must be an integer in 1..10000 (the paper uses 100), got True"),
        (f"[codec]\nvoxels = {HUGE_HEX}\n", "voxels must be an integer in 1..10000"),
        (f"[codec]\nrot_step_deg = {HUGE_HEX}\n", "rot_step_deg must be a number of degrees in [0.01, 360]"),
        ("[codec]\nbounds_min = [true, 0, 0]\n", "bounds_min must be 3 finite numbers"),
        (f"[codec]\nbounds_max = [{HUGE_HEX}, 0, 0]\n", "bounds_max must be 3 finite numbers"),
        ("[codec]\nrotation_rounding = 3\n", "[codec] rotation_rounding must be one of floor, round, got 3"),
        ("[retrieval]\nalpha" + ".b" * 60 + " = 1\n", "alpha must be a number in [0, 1], got {'b': {"),
        ("[retrieval" + ".b" * 60 + "]\n", "unknown key(s) ['b'] in [retrieval]; valid keys: alpha"),
        # A key of thousands of dotted parts would take the TOML reader quadratic time.
        (
            "[retrieval]\nalpha" + ".b" * 20_000 + " = 1\n",
            "line 2 has 20,000 '.' characters; a line here has at most 64",
        ),
        ("[retrieval" + ".b" * 500_000 + "]\n", "line 1 has 500,000 '.' characters"),
        # The file as a whole: TOML errors, integers past 4300 digits, nesting past the recursion limit.
        (f"[retrieval]\nalpha = {HUGE_DECIMAL}\n", "has an integer of more than 4300 digits"),
        (f"[retrieval]\nalpha = {DEEP_ARRAY}\n", "nests arrays or inline tables too deeply to read"),
        (f"[retrieval]\nalpha = {DEEP_TABLE}\n", "nests arrays or inline tables too deeply to read"),
        ("[retrieval]\nalpha = 0.5\nalpha = 0.6\n", "is not valid TOML: Cannot overwrite a value"),
    ],
    ids=lambda v: v[:40],
)
def test_every_bad_value_is_a_config_error_naming_the_file_field_and_range(tmp_path, toml, needle):
    path = tmp_path / "bad.toml"
    path.write_text(toml)
    with pytest.raises(ConfigError) as e:
        DRConfig.from_toml(path)
    message = str(e.value)
    assert needle in message and str(path) in message
    assert "\n" not in message and len(message) < 600


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        ({"alpha": True}, "alpha must be a number in [0, 1], got True (a boolean)"),
        ({"gamma": False}, "gamma must be a number in [0, 10], got False (a boolean)"),
        ({"k_cov": 2**63 - 1}, "k_cov must be an integer >= 0 and <= 1000, got 9223372036854775807"),
        (
            {"k_sim": 10**5000},
            "k_sim must be an integer >= 0 and <= 1000, got <an integer of about 5001 digits>",
        ),
        ({"gap_only": "yes"}, "gap_only must be true or false, got 'yes' (text); the default is true"),
        ({"gap_only": float("-inf")}, "gap_only must be true or false, got -inf"),
    ],
)
def test_retrieval_config_refuses_bools_for_numbers_and_numbers_for_bools(kwargs, needle):
    with pytest.raises(ConfigError) as e:
        RetrievalConfig(**kwargs)
    assert needle in str(e.value)


def test_numbers_of_the_right_kind_pass_and_are_normalised():
    r = RetrievalConfig(alpha=1, lam=0, beta=10, gamma=0, k_sim=1000, k_cov=0, gap_only=False)
    assert (r.alpha, r.lam, r.beta, r.gamma) == (1.0, 0.0, 10.0, 0.0)
    assert all(isinstance(v, float) for v in (r.alpha, r.lam, r.beta, r.gamma))
    assert (r.k_sim, r.k_cov, r.gap_only) == (1000, 0, False)


def test_an_oversized_or_unreadable_config_file_is_a_config_error(tmp_path):
    big = tmp_path / "big.toml"
    big.write_bytes(b"# " + b"x" * (1024**2 + 10) + b"\n")
    with pytest.raises(ConfigError, match=r"is over 1 MiB; the parser reads at most 1,048,576 bytes"):
        DRConfig.from_toml(big)
    with pytest.raises(ConfigError, match="config file not found"):
        DRConfig.from_toml(tmp_path / "missing.toml")
    with pytest.raises(ConfigError, match="cannot read the config file"):
        DRConfig.from_toml(str(tmp_path / "nul\0.toml"))


def test_fuzzed_config_files_raise_only_config_errors(tmp_path):
    """300 seeded mutations of the default TOML (the benchmark runs 1,000)."""
    from tests.security.toml_mutations import mutated_toml

    escaped = []
    for seed in range(300):
        path = tmp_path / f"c{seed}.toml"
        path.write_bytes(mutated_toml(seed))
        try:
            DRConfig.from_toml(path)
        except ConfigError as e:
            assert "\n" not in str(e) and len(str(e)) < 600, (seed, str(e)[:200])
        except Exception as e:  # noqa: BLE001 - what the test looks for
            escaped.append((seed, type(e).__name__, str(e)[:80]))
    assert escaped == []


BAD_FILES = {
    "bool": "[retrieval]\nalpha = true\n",
    "huge_int": f"[retrieval]\nk_cov = {HUGE_DECIMAL}\n",
    "deep": f"[retrieval]\nalpha = {DEEP_ARRAY}\n",
    "syntax": "[retrieval\n",
}


@pytest.mark.parametrize("name", sorted(BAD_FILES))
def test_dr_retrieve_prints_one_line_for_a_bad_config(tmp_path, capsys, name):
    from dr_core.cli import main

    path = tmp_path / "bad.toml"
    path.write_text(BAD_FILES[name])
    rc = main(["retrieve", "--library", str(tmp_path / "lib"), "--plan", "Reach[a]", "--config", str(path)])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dr retrieve: error: ") and str(path) in lines[0]


def test_dr_retrieve_as_a_command_has_no_traceback(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    path = tmp_path / "bad.toml"
    path.write_text(BAD_FILES["deep"])
    repo = Path(__file__).resolve().parents[1]
    p = subprocess.run(
        [sys.executable, "-m", "dr_core", "retrieve", "--library", str(tmp_path / "lib")]
        + ["--plan", "Reach[a]", "--config", str(path)],
        capture_output=True,
        text=True,
        cwd=repo,
        timeout=300,
    )
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr[-500:]
    assert p.stderr.strip().splitlines() == [
        f"dr retrieve: error: config file {path} nests arrays or inline tables too deeply to read; "
        "a config file needs a few levels at most"
    ]
