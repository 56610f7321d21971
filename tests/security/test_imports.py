"""Item 2 and 5: untrusted RLBench folders cannot stall or bloat the importing process, escape
the dataset, change the allow-list, or drop demos silently."""

from __future__ import annotations

import resource
import shutil
import time

import numpy as np
import pytest

from dr_core.decompose.importers import import_rlbench
from dr_core.decompose.importers.rlbench_pickle import RLBenchDemo, dumps_rlbench, safe_loads
from dr_core.decompose.importers.sandbox import SandboxLimits
from dr_core.exceptions import DRError
from tests.rlbench_fixture import write_dataset, write_episode
from tests.security.payloads import BOMBS, call, glob, long, text, tup

EPISODES = "stack_blocks/all_variations/episodes"


def rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


@pytest.mark.parametrize("name", sorted(BOMBS))
def test_each_small_bomb_is_refused_or_harmless_in_process(name):
    data, _ = BOMBS[name]
    assert len(data) < 1024
    before, start = rss_mb(), time.perf_counter()
    try:
        safe_loads(data)
    except DRError:
        pass
    assert time.perf_counter() - start < 1.0
    assert rss_mb() - before < 100


def test_a_pickle_cannot_change_the_allow_list_for_later_files():
    for name in ("mutate_codecs_defaults", "mutate_record_class", "mutate_shared_dtype"):
        try:
            safe_loads(BOMBS[name][0])
        except DRError:
            pass
    assert np.dtype("f8").byteorder == "=" and np.dtype("f8").isnative
    assert isinstance(RLBenchDemo.__dict__["observations"], property)
    # Protocol 2 spells bytes as _codecs.encode(text, 'latin1'): still decoded as before.
    assert safe_loads(dumps_rlbench(b"\x00\xffab", protocol=2)) == b"\x00\xffab"


def _dataset(tmp_path, episodes=3):
    write_dataset(tmp_path / "data", episodes=episodes)
    return tmp_path / "data"


def test_bombs_in_a_dataset_cost_one_episode_each_in_a_limited_child(tmp_path):
    names = ["bytearray_of_int", "large_memo_index", "reconstruct_huge_shape", "set_of_range"]
    root = _dataset(tmp_path, episodes=len(names) + 2)
    for i, name in enumerate(names, start=1):
        (root / EPISODES / f"episode{i}" / "low_dim_obs.pkl").write_bytes(BOMBS[name][0])
    (root / EPISODES / "episode5" / "variation_descriptions.pkl").write_bytes(BOMBS["self_sharing_list"][0])
    start = time.perf_counter()
    report = import_rlbench(root, sandbox=SandboxLimits(memory_bytes=512 * 1024**2))
    assert time.perf_counter() - start < 30
    assert [d.id for d in report.demos] == ["rlbench-stack_blocks-var0-ep0"]
    assert len(report.errors) == 5
    messages = " ".join(e.message for e in report.errors)
    assert "the limit is" in messages and "non-empty list of strings" in messages


def test_the_child_memory_limit_contains_what_the_checks_allow(tmp_path):
    root = _dataset(tmp_path, episodes=2)
    # 240 MB: under the per-array cap, over a 128 MiB child.
    big = (
        b"\x80\x02"
        + call(
            glob("numpy._core.multiarray", "_reconstruct"),
            glob("numpy", "ndarray"),
            tup(long(30_000_000)),
            text("f8"),
        )
        + b"."
    )
    (root / EPISODES / "episode1" / "low_dim_obs.pkl").write_bytes(big)
    before = rss_mb()
    report = import_rlbench(root, sandbox=SandboxLimits(memory_bytes=128 * 1024**2))
    assert len(report.demos) == 1 and "memory limit" in report.errors[0].message
    assert rss_mb() - before < 100  # the parent never held it


def test_an_episode_over_the_time_limit_is_killed_and_skipped(tmp_path):
    root = _dataset(tmp_path, episodes=2)
    report = import_rlbench(root, sandbox=SandboxLimits(seconds_per_episode=0.001, start_timeout_s=120))
    # The child's start-up has its own limit: the first episode gets 0.001 s like the others.
    assert [e.episode for e in report.errors] == [0, 1]
    assert "took longer than 0.001 s" in report.errors[0].message


def test_a_dashboard_import_reads_in_a_child_process(tmp_path, monkeypatch):
    import dr_core.decompose.importers.rlbench as rl
    from dr_core.workbench.importing import import_rlbench_folder

    def in_this_process(*a, **k):
        raise AssertionError("imported in the server process")

    monkeypatch.setattr(rl, "import_episode", in_this_process)  # the spawned child is unaffected
    root = _dataset(tmp_path, episodes=1)
    summary, report = import_rlbench_folder(str(root), str(tmp_path / "lib"))
    assert report["demos"] == ["rlbench-stack_blocks-var0-ep0"] and not report["errors"]


def test_symlinks_leaving_the_dataset_are_refused(tmp_path):
    root = _dataset(tmp_path, episodes=3)
    outside = tmp_path / "outside"
    write_episode(outside / "episode9")
    shutil.rmtree(root / EPISODES / "episode2")
    (root / EPISODES / "episode2").symlink_to(outside / "episode9")  # an episode folder
    rgb = root / EPISODES / "episode1" / "front_rgb" / "0.png"
    rgb.unlink()
    rgb.symlink_to(outside / "episode9" / "front_rgb" / "0.png")  # an image
    report = import_rlbench(root, sandbox=None)
    assert [d.id for d in report.demos] == ["rlbench-stack_blocks-var0-ep0"]
    assert all("outside the dataset" in e.message for e in report.errors) and len(report.errors) == 2


def test_a_bad_task_folder_is_reported_and_the_rest_imports(tmp_path):
    from dr_core.decompose.importers import save_to_library

    root = _dataset(tmp_path, episodes=1)
    write_episode(root / "bad task/all_variations/episodes/episode0", task="bad task")
    report = import_rlbench(root, sandbox=None)
    assert [d.task for d in report.demos] == ["stack_blocks"]
    assert "task folder 'bad task' cannot name a demo" in report.errors[0].message
    save_to_library(report.demos, tmp_path / "lib")


def test_colliding_episode_ids_are_an_error(tmp_path):
    root = _dataset(tmp_path, episodes=2)
    shutil.copytree(root / EPISODES / "episode1", root / EPISODES / "episode0001")
    report = import_rlbench(root, sandbox=None)
    assert len(report.demos) == 2 and not report.ok
    msg = report.errors[0].message
    assert "both make demo id 'rlbench-stack_blocks-var1-ep1'" in msg
    assert "episode1" in msg and "episode0001" in msg and "rename one folder" in msg
