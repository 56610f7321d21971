"""``dr build-library``: builds, resumes, refuses mismatched or unknown inputs."""

from __future__ import annotations

import pytest

from dr_core.cli import main
from dr_core.data.store import LibraryStore, load_library
from dr_core.envs import task_names
from dr_core.envs.mujoco.render import render_available

RENDER_OK, RENDER_WHY = render_available()
needs_gl = pytest.mark.skipif(not RENDER_OK, reason=f"no headless GL backend: {RENDER_WHY}")


@needs_gl
def test_build_then_resume(tmp_path, capsys):
    out = tmp_path / "lib"
    rc = main(
        [
            "build-library",
            "--tasks",
            "push_buttons",
            "--episodes-per-task",
            "1",
            "--out",
            str(out),
            "--no-progress",
        ]
    )
    assert rc == 0
    assert "added 1" in capsys.readouterr().out
    rc = main(
        [
            "build-library",
            "--tasks",
            "push_buttons,close_box",
            "--episodes-per-task",
            "2",
            "--out",
            str(out),
            "--no-progress",
        ]
    )
    assert rc == 0
    assert "added 3, already present 1" in capsys.readouterr().out
    lib = load_library(out)
    assert sorted(d.id for d in lib) == [
        "close_box-0000",
        "close_box-0001",
        "push_buttons-0000",
        "push_buttons-0001",
    ]
    assert all(d.is_labelled for d in lib)
    assert set(lib.metadata.tasks) == {"push_buttons", "close_box"}
    with LibraryStore.open(out) as s:
        assert s.initial_state("close_box-0001")["task"] == "close_box"
        assert s.missing_images() == []
        assert all(d.keyframes[0].images["front"].is_file() for d in lib)


def test_build_is_deterministic(tmp_path):
    from dr_core.decompose.build import build_library

    a = build_library(tmp_path / "a", tasks=["open_drawer"], episodes_per_task=1, progress=False, cameras=())
    b = build_library(tmp_path / "b", tasks=["open_drawer"], episodes_per_task=1, progress=False, cameras=())
    assert a.added == b.added == ["open_drawer-0000"]
    assert load_library(tmp_path / "a").demos == load_library(tmp_path / "b").demos


@needs_gl
def test_mismatched_resume_and_unknown_tasks_fail_clearly(tmp_path, capsys):
    out = tmp_path / "lib"
    assert (
        main(
            [
                "build-library",
                "--tasks",
                "push_buttons",
                "--episodes-per-task",
                "1",
                "--out",
                str(out),
                "--no-progress",
            ]
        )
        == 0
    )
    capsys.readouterr()
    rc = main(
        [
            "build-library",
            "--tasks",
            "push_buttons",
            "--episodes-per-task",
            "1",
            "--out",
            str(out),
            "--image-size",
            "64x64",
            "--no-progress",
        ]
    )
    assert rc == 2 and "image_size" in capsys.readouterr().err
    rc = main(["build-library", "--tasks", "make_coffee", "--out", str(tmp_path / "x"), "--no-progress"])
    assert rc == 2 and f"tasks: {task_names()[0]}" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["build-library", "--image-size", "big", "--out", str(tmp_path / "y")])


@needs_gl
def test_display_cameras_webp_and_the_recorded_command(tmp_path, capsys):
    out = tmp_path / "lib"
    cams = "front,overhead,left_shoulder,right_shoulder,wrist"
    argv = ["build-library", "--tasks", "lamp_on", "--episodes-per-task", "1", "--out", str(out),
            "--display-cameras", cams, "--image-format", "webp", "--no-progress"]  # fmt: skip
    assert main(argv) == 0
    with LibraryStore.open(out) as store:
        meta = store.metadata
        demo = next(iter(store.demos()))
    b = meta.builder
    assert b["phi_vis_camera"] == "front" and b["display_cameras"] == cams.split(",")
    assert b["command"].startswith("dr build-library --tasks lamp_on --episodes-per-task 1")
    assert "--display-cameras " + cams in b["command"] and "--image-format webp" in b["command"]
    kf = demo.keyframes[1]
    assert set(kf.images) == {"front", *(c + "_display" for c in cams.split(","))}
    from PIL import Image

    with Image.open(kf.images["front"]) as im:
        assert im.format == "WEBP" and im.size == (128, 128)
    with Image.open(kf.images["wrist_display"]) as im:
        assert im.size == (256, 256)
    assert main(["build-library", "--tasks", "lamp_on", "--out", str(tmp_path / "y"),
                 "--display-cameras", "side", "--no-progress"]) == 2  # fmt: skip
    assert "valid cameras: front" in capsys.readouterr().err
