"""Importing RLBench episode folders: keyframes, actions, object positions, per-episode errors."""

from __future__ import annotations

import os
import pickle
import re

import numpy as np
import pytest

from dr_core.actions import ActionCodec
from dr_core.decompose.importers.batch import import_rlbench
from dr_core.decompose.importers.exceptions import RLBenchImportError
from dr_core.decompose.importers.rlbench import (
    RLBenchImportConfig,
    find_episodes,
    import_episode,
    load_object_names,
    save_to_library,
)
from dr_core.decompose.keyframes import discover_keyframes
from dr_core.exceptions import LibraryError
from tests.rlbench_fixture import OBJECT_NAMES, write_episode

NAMED = RLBenchImportConfig(object_names=OBJECT_NAMES)


def test_find_episodes_reads_task_and_layout(rlbench_dataset, tmp_path):
    root, _ = rlbench_dataset
    refs = find_episodes(root)
    assert [(r.task, r.episode) for r in refs] == [
        ("put_rubbish_in_bin", 0),
        ("put_rubbish_in_bin", 1),
        ("stack_blocks", 0),
        ("stack_blocks", 1),
    ]
    assert [r.task for r in find_episodes(root / "stack_blocks")] == ["stack_blocks"] * 2
    one = find_episodes(root / "stack_blocks" / "all_variations" / "episodes" / "episode1")
    assert [(r.task, r.episode) for r in one] == [("stack_blocks", 1)]
    # The older per-variation layout: <task>/variation3/episodes/episode0.
    write_episode(tmp_path / "close_jar" / "variation3" / "episodes" / "episode0", task="close_jar")
    (ref,) = find_episodes(tmp_path)
    assert (ref.task, ref.variation) == ("close_jar", 3)


def test_unknown_task_filter_lists_the_tasks_found(rlbench_dataset):
    root, _ = rlbench_dataset
    with pytest.raises(RLBenchImportError, match="close_jar.*tasks found: put_rubbish_in_bin, stack_blocks"):
        find_episodes(root, tasks=["close_jar"])
    with pytest.raises(RLBenchImportError, match="not found"):
        find_episodes(root / "nope")


def test_import_builds_demos_with_core_keyframes_and_codec_actions(rlbench_dataset):
    root, episodes = rlbench_dataset
    report = import_rlbench(root, NAMED, tasks=["stack_blocks"])
    assert report.ok and report.episodes_found == 2 and len(report.demos) == 2
    demo, ep = report.demos[0], episodes[0]
    assert demo.id == "rlbench-stack_blocks-var0-ep0"
    assert demo.task == "stack_blocks" and demo.variation == 0
    assert demo.instruction == ep.description
    expected = [0] + discover_keyframes(ep.gripper_open, ep.joint_velocities)
    assert [k.frame for k in demo.keyframes] == expected
    # The gripper changes state at the grasp and the release: both are keyframes.
    changes = [i for i in range(1, len(ep.gripper_open)) if ep.gripper_open[i] != ep.gripper_open[i - 1]]
    assert set(changes) <= set(expected)
    codec = ActionCodec.rlbench()
    for kf in demo.segments:
        pose = ep.gripper_poses[kf.frame]
        np.testing.assert_allclose(kf.gripper_pose.position, pose[:3])
        # RLBench's xyzw (1, 0, 0, 0) is wxyz (0, 1, 0, 0).
        np.testing.assert_allclose(kf.gripper_pose.quat_wxyz, (0.0, 1.0, 0.0, 0.0), atol=1e-12)
        assert kf.gripper_open == (ep.gripper_open[kf.frame] > 0.5)
        assert kf.action.discrete == codec.encode(pose[:3], kf.gripper_pose.quat_wxyz, kf.gripper_open)
    assert demo.keyframes[0].action is None
    assert demo.is_labelled is False  # ready for annotation


def test_object_positions_are_the_mean_world_point_over_cameras(rlbench_dataset):
    root, episodes = rlbench_dataset
    report = import_rlbench(root, NAMED)
    for demo, ep in zip(
        sorted(report.demos, key=lambda d: d.id),
        sorted(episodes, key=lambda e: (e.task, e.episode)),
        strict=True,
    ):
        scene = demo.keyframes[0].scene
        assert sorted(scene) == ["green_target", "red_block"]  # the table (unnamed id) is left out
        for name, expected in ep.positions.items():
            # Exact up to the 24-bit depth quantisation (~0.3 micrometres here).
            np.testing.assert_allclose(scene[name].position, expected, atol=1e-5)


def test_images_are_kept_for_the_requested_cameras(rlbench_dataset):
    root, _ = rlbench_dataset
    cfg = RLBenchImportConfig(object_names=OBJECT_NAMES, image_cameras=("front", "overhead", "wrist"))
    report = import_rlbench(root / "stack_blocks", cfg)
    kf = report.demos[0].keyframes[2]
    assert sorted(kf.images) == ["front", "overhead"]
    assert kf.images["front"].name == f"{kf.frame}.png"
    assert any("wrist" in w.message for w in report.warnings)


def test_names_from_misc_or_placeholder_names_with_a_warning(tmp_path):
    ep = write_episode(tmp_path / "t" / "all_variations" / "episodes" / "episode0", names_in_misc=True)
    demo, warnings = import_episode(find_episodes(tmp_path)[0])
    assert sorted(demo.keyframes[0].scene) == ["green_target", "red_block"]
    np.testing.assert_allclose(
        demo.keyframes[0].scene["red_block"].position, ep.positions["red_block"], atol=1e-5
    )
    ep2 = write_episode(tmp_path / "u" / "all_variations" / "episodes" / "episode0")
    demo2, warnings2 = import_episode(find_episodes(tmp_path / "u")[0])
    assert "object_83" in demo2.keyframes[0].scene and "object_7" in demo2.keyframes[0].scene
    assert any("--object-names" in w for w in warnings2)
    np.testing.assert_allclose(
        demo2.keyframes[0].scene["object_83"].position, ep2.positions["red_block"], atol=1e-5
    )


def test_object_name_file_flat_or_per_task(tmp_path):
    flat = tmp_path / "flat.json"
    flat.write_text('{"83": "red_block"}')
    assert load_object_names(flat) == {83: "red_block"}
    per = tmp_path / "per.json"
    per.write_text('{"stack_blocks": {"83": "cube"}}')
    cfg = RLBenchImportConfig(object_names=load_object_names(per))
    assert cfg.names_for("stack_blocks") == {83: "cube"} and cfg.names_for("close_jar") is None
    bad = tmp_path / "bad.json"
    bad.write_text('{"block": "red"}')
    with pytest.raises(RLBenchImportError, match="integer mask ids"):
        load_object_names(bad)


def _episode(root, n):
    return root / "stack_blocks" / "all_variations" / "episodes" / f"episode{n}"


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (lambda p: (p / "low_dim_obs.pkl").unlink(), "missing low-dim pickle"),
        (lambda p: (p / "low_dim_obs.pkl").write_bytes(b"\x80\x04\x95garbage"), "corrupt low-dim pickle"),
        (lambda p: (p / "low_dim_obs.pkl").write_bytes(pickle.dumps({"a": 1})), "holds a dict"),
        (lambda p: (p / "variation_descriptions.pkl").unlink(), "missing descriptions pickle"),
        (
            lambda p: (p / "variation_descriptions.pkl").write_bytes(pickle.dumps(3)),
            "non-empty list of strings",
        ),
        (lambda p: (p / "front_depth" / "0.png").unlink(), "missing image .*front_depth/0.png"),
        (
            lambda p: (p / "overhead_mask" / "0.png").write_bytes(b"not a png"),
            "corrupt image .*overhead_mask/0.png",
        ),
        (lambda p: (p / "front_rgb" / "38.png").unlink(), "missing image .*front_rgb/38.png"),
    ],
)
def test_a_damaged_episode_is_reported_and_the_rest_import(fresh_dataset, damage, message):
    root, _ = fresh_dataset
    damage(_episode(root, 1))
    report = import_rlbench(root, NAMED)
    assert [d.id for d in report.demos] == ["rlbench-stack_blocks-var0-ep0", "rlbench-stack_blocks-var0-ep2"]
    (err,) = report.errors
    assert err.episode == 1 and err.task == "stack_blocks"
    assert re.search(message, err.message), err.message
    assert "1 failed" in report.summary() and str(_episode(root, 1)) in report.summary()


def test_a_malicious_episode_is_refused_and_the_rest_import(fresh_dataset, tmp_path):
    root, _ = fresh_dataset
    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    (_episode(root, 0) / "low_dim_obs.pkl").write_bytes(pickle.dumps(Evil()))
    report = import_rlbench(root, NAMED)
    assert len(report.demos) == 2 and not marker.exists()
    assert "refused to load global" in report.errors[0].message


def test_missing_variation_number_falls_back_to_the_folder_with_a_warning(fresh_dataset):
    root, _ = fresh_dataset
    (_episode(root, 1) / "variation_number.pkl").unlink()
    report = import_rlbench(root, NAMED)
    assert report.ok
    assert any("variation_number.pkl" in w.message for w in report.warnings)


def test_import_into_the_library_store_round_trips(rlbench_dataset, tmp_path):
    from dr_core.data.store import LibraryStore, load_library

    root, _ = rlbench_dataset
    report = import_rlbench(root, NAMED)
    lib_dir = save_to_library(report.demos, tmp_path / "lib", NAMED, source=root)
    lib = load_library(lib_dir)
    assert sorted(d.id for d in lib.demos) == sorted(d.id for d in report.demos)
    by_id = {d.id: d for d in lib.demos}
    original = report.demos[0]
    stored = by_id[original.id]
    assert stored == original  # images are not part of equality; everything else is
    img = stored.keyframes[1].images["front"]
    assert img.is_file() and img.is_relative_to(lib_dir)  # the library holds its own copy
    meta = lib.metadata
    assert meta.suite == "rlbench" and meta.bounds_min == (-0.3, -0.5, 0.6)
    assert meta.tasks["put_rubbish_in_bin"].split == "unseen" and meta.tasks["put_rubbish_in_bin"].level == 1
    assert meta.tasks["stack_blocks"].objects == ("green_target", "red_block")
    # Re-importing replaces demos instead of failing; another codec is refused.
    save_to_library(report.demos[:1], lib_dir, NAMED)
    with LibraryStore.open(lib_dir) as store:
        assert len(store) == len(report.demos)
    with pytest.raises(LibraryError, match="codec bounds"):
        save_to_library(report.demos[:1], lib_dir, RLBenchImportConfig(codec=ActionCodec.rlbench(voxels=50)))
