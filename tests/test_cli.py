"""The ``dr`` command line: real runs, clear errors, no tracebacks."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from dr_core.cli import main
from dr_core.data.library_json import save_library_json


@pytest.fixture
def library(tmp_path, make_demo):
    demos = [
        make_demo(
            ["Reach[red_block]", "Grasp[red_block]", "Move[red_block, bin]", "Release[red_block]"],
            [True, True, False, False, True],
            demo_id="pick-0",
        ),
        make_demo(["Reach[button]", "Press[button]"], demo_id="press-0", task="push_button"),
        make_demo(["Reach[drawer]", "Open[drawer]"], demo_id="drawer-0", task="open_drawer"),
    ]
    path = tmp_path / "lib.json"
    save_library_json(path, demos)
    return path


def test_retrieve_json(library, capsys):
    rc = main(
        [
            "retrieve",
            "--library",
            str(library),
            "--plan",
            "Reach[drawer], Open[drawer], Reach[button], Press[button]",
            "--k-sim",
            "1",
            "--json",
        ]
    )
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    # press-0 and drawer-0 tie on plan similarity (0.567); the tie goes to library order.
    assert out["demos"][0]["demo_id"] == "press-0" and out["demos"][0]["library"] == "dynamic"
    assert out["demos"][1]["demo_id"] == "drawer-0" and out["demos"][1]["library"] == "coverage"
    assert out["demos"][1]["new_tokens"] == ["V:Open", "B:Reach->Open"]
    assert out["config"]["k_sim"] == 1


def test_retrieve_table_with_features(library, tmp_path, capsys):
    feats = tmp_path / "f.npy"
    np.save(feats, np.eye(3, 4))
    rc = main(
        [
            "retrieve",
            "--library",
            str(library),
            "--plan-from-demo",
            "pick-0",
            "--features",
            str(feats),
            "--query-demo",
            "press-0",
        ]
    )
    assert rc == 0
    out = capsys.readouterr().out
    assert "pick-0" in out and "press-0" not in out.split("plan tokens")[0].split("\n", 2)[2]
    assert "gap after the coverage library" in out and "gap tokens in no library demo" in out


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--plan", "Jump[a]"], "plan step 1: unknown verb 'Jump'"),
        (["--plan", "Reach[a]", "--alpha", "3"], "alpha must be a number in [0, 1]"),
        (["--plan-from-demo", "nope"], "no demo with id 'nope'"),
        (["--plan", "Reach[a]", "--pin", "nope"], "unknown demo id 'nope'"),
    ],
)
def test_errors_are_one_line_without_traceback(library, capsys, extra, needle):
    rc = main(["retrieve", "--library", str(library), *extra])
    err = capsys.readouterr().err
    assert rc == 2 and needle in err and "Traceback" not in err


def test_missing_library(tmp_path, capsys):
    assert main(["retrieve", "--library", str(tmp_path / "x.json"), "--plan", "Reach[a]"]) == 2
    assert "library file not found" in capsys.readouterr().err


def test_module_entry_point(library):
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "dr_core",
            "retrieve",
            "--library",
            str(library),
            "--plan",
            "Press[button]",
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["demos"][0]["demo_id"] == "press-0"
