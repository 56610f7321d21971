"""Item 5: the inputs that raised ValueError, OverflowError, TypeError, KeyError or
JSONDecodeError (or took seconds) now raise the project's errors, naming what is valid."""

from __future__ import annotations

import json
import sqlite3
import time

import pytest

from dr_core.config import CodecConfig, DRConfig
from dr_core.data.store import LibraryCorruptError, LibraryStore
from dr_core.exceptions import ConfigError
from dr_core.recompose.prompting import parse_actions

CODEC = CodecConfig().make_codec()  # the config's codec: the paper's grid, positions 0..99


def test_a_4301_digit_value_is_out_of_range_not_a_value_error():
    r = parse_actions("[" + "9" * 4301 + ",0,0,0,0,0,0]", CODEC)
    assert [i.kind for i in r.issues] == ["out_of_range"] and "(valid 0..99)" in r.issues[0].message
    assert len(r.issues[0].message) < 300


@pytest.mark.parametrize(
    "reply",
    [
        "a " * 10_000 + "[1]",  # was quadratic: a regex search over everything before each list
        "[1, 2, 3, 4, 5, 6, 1] " * 1_000,
        "Grasp" * 4_000 + "[x]",
        "[" * 20_000,
    ],
)
def test_parsing_is_linear(reply):
    start = time.perf_counter()
    parse_actions(reply, CODEC)
    parse_actions(reply * 4, CODEC)
    assert time.perf_counter() - start < 1.0  # 5.3 s for a 20 kB reply before


@pytest.mark.parametrize(
    "kw, valid",
    [
        ({"voxels": "abc"}, "voxels must be an integer in 1..10000"),
        ({"voxels": float("inf")}, "voxels must be an integer"),
        ({"voxels": 10**30}, "voxels must be an integer"),
        ({"bounds_max": (float("inf"), 0.5, 1.6)}, "bounds_max must be 3 finite numbers"),
        ({"bounds_min": ("a", 0, 0)}, "bounds_min must be 3 finite numbers"),
        ({"rot_step_deg": float("nan")}, "rot_step_deg must be a number of degrees"),
        ({"rot_step_deg": 1e-300}, "rot_step_deg must be a number of degrees"),
    ],
)
def test_bad_codec_values_are_config_errors(kw, valid):
    with pytest.raises(ConfigError, match=valid):
        CodecConfig(**kw)


def test_a_folder_given_as_the_config_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="is a folder; give a TOML file"):
        DRConfig.from_toml(tmp_path)
    (tmp_path / "c.toml").write_text("[codec]\nvoxels = inf\n")
    with pytest.raises(ConfigError, match="voxels must be an integer"):
        DRConfig.from_toml(tmp_path / "c.toml")


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--config", "{tmp}"], "is a folder"),
        (["--rot-step-deg", "inf"], "rot_step_deg must be"),
        (["--bounds-max", "inf", "0", "0"], "bounds_max must be 3 finite numbers"),
    ],
)
def test_the_cli_prints_an_error_not_a_traceback(argv, message, tmp_path, library, capsys):
    from dr_core.cli import main

    rc = main(
        ["retrieve", "--library", str(library), "--plan", "Reach[red_block]"]
        + [a.format(tmp=tmp_path) for a in argv]
    )
    err = capsys.readouterr().err
    assert rc == 2 and message in err and "Traceback" not in err


def _set_meta(library, key, value):
    with sqlite3.connect(library / "library.db") as c:
        c.execute("UPDATE meta SET value = ? WHERE key = ?", (value, key))


BASE = {"suite": "s", "bounds_min": [0, 0, 0], "bounds_max": [1, 1, 1]}


@pytest.mark.parametrize(
    "key, value, message",
    [
        ("metadata", "[]", "library metadata must be a JSON object with suite, bounds_min, bounds_max"),
        ("metadata", "null", "library metadata must be a JSON object"),
        ("metadata", "{not json", "unreadable metadata"),
        ("metadata", json.dumps({**BASE, "bounds_max": [1, 1, "x"]}), "bounds_max must be 3 finite"),
        ("metadata", json.dumps({**BASE, "tasks": []}), "'tasks' must map"),
        ("metadata", json.dumps({**BASE, "tasks": {"t": 3}}), "task in the library metadata must be a table"),
        ("schema_version", "abc", "schema_version 'abc'; it must be an integer"),
    ],
)  # fmt: skip
def test_bad_library_metadata_is_a_library_error(library, key, value, message):
    _set_meta(library, key, value)
    with pytest.raises(LibraryCorruptError, match=message):
        LibraryStore.open(library)


@pytest.mark.parametrize("data", ["{broken", "[]", '{"frame": 1}', '{"frame": "x", "gripper_pose": 1}'])
def test_one_bad_keyframe_row_names_the_demo(library, data):
    with sqlite3.connect(library / "library.db") as c:
        c.execute("UPDATE keyframes SET data = ? WHERE demo_id = 'pick-0000' AND idx = 1", (data,))
    with (
        LibraryStore.open(library) as store,
        pytest.raises(LibraryCorruptError, match="demo 'pick-0000', keyframe 1"),
    ):
        store.get_demo("pick-0000")
