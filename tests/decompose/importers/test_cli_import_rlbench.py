"""``dr import-rlbench`` end to end on a generated fixture."""

from __future__ import annotations

import json

from dr_core.cli import main
from dr_core.data.store import load_library
from tests.rlbench_fixture import OBJECT_NAMES


def test_cli_imports_into_a_library_and_reports(rlbench_dataset, tmp_path, capsys):
    root, _ = rlbench_dataset
    names = tmp_path / "names.json"
    names.write_text(json.dumps({str(k): v for k, v in OBJECT_NAMES.items()}))
    rc = main(["import-rlbench", str(root), "--out", str(tmp_path / "lib"), "--tasks", "stack_blocks",
               "--object-names", str(names)])  # fmt: skip
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "2 of 2 episodes imported" in out and "stack_blocks: 2 demos" in out
    lib = load_library(tmp_path / "lib")
    assert len(lib) == 2 and set(lib.demos[0].keyframes[0].scene) == {"green_target", "red_block"}


def test_cli_reports_bad_episodes_and_exits_nonzero(tmp_path, capsys):
    from tests.rlbench_fixture import write_dataset

    write_dataset(tmp_path / "data", episodes=2)
    (tmp_path / "data/stack_blocks/all_variations/episodes/episode1/low_dim_obs.pkl").write_bytes(b"junk")
    rc = main(["import-rlbench", str(tmp_path / "data"), "--out", str(tmp_path / "lib"), "--json"])
    report = json.loads(capsys.readouterr().out)
    assert rc == 1
    assert report["demos"] == ["rlbench-stack_blocks-var0-ep0"]
    assert "corrupt low-dim pickle" in report["errors"][0]["message"]
    assert report["library"] == str(tmp_path / "lib")


def test_cli_errors_name_what_is_valid(rlbench_dataset, tmp_path, capsys):
    root, _ = rlbench_dataset
    rc = main(["import-rlbench", str(root), "--out", str(tmp_path / "lib"), "--tasks", "close_jar"])
    assert rc == 2
    assert "tasks found: put_rubbish_in_bin, stack_blocks" in capsys.readouterr().err
