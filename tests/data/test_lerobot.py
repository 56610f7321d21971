"""LeRobot interchange, end to end with the real lerobot package (in .venv-lerobot): export a
library with lerobot's writer, load it with lerobot, import it back; import a dense sim
recording that has no labels; and every kind of bad input, with nothing half-written."""

from __future__ import annotations

import json
import shutil
import subprocess
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from dr_core.cli import main
from dr_core.data.lerobot import LeRobotError, export_lerobot, find_lerobot_python
from dr_core.data.store import LibraryStore, load_library, shipped_library_path
from dr_core.decompose.importers.lerobot import LeRobotImportConfig, import_lerobot
from tests.lerobot_fixture import write_sim_dataset

pytestmark = pytest.mark.slow

# Twelve demos of twelve tasks: pick-and-place, articulated (drawer, tap) and tasks whose
# gripper never changes (buttons, sliding, sweeping).
TASKS = (
    "put_block_in_bin",
    "stack_blocks",
    "open_drawer",
    "turn_tap",
    "push_buttons",
    "slide_block_to_color_target",
    "sweep_to_dustpan_of_size",
    "close_jar",
    "place_cups",
    "put_item_in_drawer",
    "close_box",
    "meat_off_grill",
)


def _in_memory(demo):
    kfs = []
    for k in demo.keyframes:
        imgs = {}
        for cam, ref in k.images.items():
            if cam == "front":
                with Image.open(ref) as im:
                    imgs[cam] = np.asarray(im.convert("RGB"))
        kfs.append(replace(k, images=imgs))
    return replace(demo, keyframes=tuple(kfs))


@pytest.fixture(scope="module")
def small_library(tmp_path_factory) -> Path:
    """A library of one shipped demo per task of TASKS, one reviewed."""
    lib = load_library(shipped_library_path())
    out = tmp_path_factory.mktemp("lib") / "library"
    with LibraryStore.create(out, lib.metadata) as store:
        for task in TASKS:
            store.add_demo(_in_memory(lib.by_task(task)[0]))
        store.mark_reviewed(lib.by_task(TASKS[0])[0].id)
    return out


@pytest.fixture(scope="module")
def exported(small_library, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ds") / "dataset"
    report = export_lerobot(small_library, out)
    assert report.episodes == len(TASKS)
    return out


@pytest.fixture(scope="module")
def sim_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("sim") / "sim_recordings"
    return write_sim_dataset(root, [("put_block_in_bin", 0), ("open_drawer", 1), ("push_buttons", 2)])


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


# -- export ------------------------------------------------------------------------------------
def test_lerobot_itself_loads_the_export_with_the_labels_as_subtasks(exported, small_library):
    script = (
        "import json, sys\n"
        "from lerobot.datasets.lerobot_dataset import LeRobotDataset\n"
        f"ds = LeRobotDataset('local/dataset', root={str(exported)!r}, video_backend='pyav')\n"
        "first = ds.meta.episodes[1]['dataset_from_index']\n"
        "items = [ds[first + i] for i in range(3)]\n"
        "print(json.dumps({'episodes': ds.meta.total_episodes, 'frames': ds.meta.total_frames,\n"
        "  'subtasks': [it['subtask'] for it in items], 'task': items[0]['task'],\n"
        "  'image': list(items[0]['observation.images.front'].shape)}))\n"
    )
    env = {"HF_HUB_OFFLINE": "1", "PATH": "/usr/bin:/bin"}
    out = subprocess.run(
        [str(find_lerobot_python()), "-c", script], capture_output=True, text=True, env=env, timeout=300
    )
    assert out.returncode == 0, out.stderr[-2000:]
    got = json.loads(out.stdout.strip().splitlines()[-1])
    demo = load_library(small_library).demos[1]
    assert got["episodes"] == len(TASKS)
    assert got["task"] == demo.instruction
    # Frame j starts segment j + 1: its subtask is that segment's label.
    assert got["subtasks"] == [str(s) for s in demo.skills[:3]]
    assert got["image"] == [3, 128, 128]
    info = json.loads((exported / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0"
    assert {"subtask_index", "observation.state", "action", "observation.images.front"} <= set(
        info["features"]
    )
    assert (exported / "meta" / "subtasks.parquet").is_file()
    assert list((exported / "videos").rglob("*.mp4"))


def test_a_round_trip_gives_back_the_same_demos_keyframes_and_labels(exported, small_library, tmp_path):
    report = import_lerobot(exported, tmp_path / "back")
    assert report.ok, report.problems
    original = load_library(small_library)
    back = load_library(tmp_path / "back")
    assert [d.id for d in back.demos] == [d.id for d in original.demos]
    for a, b in zip(original.demos, back.demos, strict=True):
        assert a == b, a.id  # every keyframe, pose, action, object position and label
        assert [s.source for s in a.skills] == [s.source for s in b.skills]
        for ka, kb in zip(a.keyframes, b.keyframes, strict=True):
            pa = np.asarray(Image.open(ka.images["front"]).convert("RGB"), dtype=float)
            pb = np.asarray(Image.open(kb.images["front"]).convert("RGB"), dtype=float)
            assert np.abs(pa - pb).mean() < 8.0  # the video is lossy; the scene is the same
    assert back.metadata.to_dict() | {"created_at": 0} == original.metadata.to_dict() | {"created_at": 0}


def test_export_refuses_an_existing_folder_and_an_unknown_camera(small_library, tmp_path):
    (tmp_path / "taken").mkdir()
    with pytest.raises(LeRobotError, match="already exists"):
        export_lerobot(small_library, tmp_path / "taken")
    with pytest.raises(LeRobotError, match=r"cameras \['wrist'\] are not in the library; it has \['front'\]"):
        export_lerobot(small_library, tmp_path / "new", cameras=("wrist",))
    assert not (tmp_path / "new").exists()


# -- Rerun -----------------------------------------------------------------------------------------
def test_a_demo_becomes_a_rerun_recording_that_rerun_reads_back(small_library, tmp_path, capsys):
    demo = load_library(small_library).demos[0]
    out = tmp_path / "rec" / f"{demo.id}.rrd"
    assert main(["export-rerun", str(small_library), "--demo", demo.id, "--out", str(out)]) == 0
    assert f"wrote {demo.id} ({len(demo.keyframes)} keyframes, cameras front" in capsys.readouterr().out
    check = (
        "import json, sys, rerun.dataframe as rdf\n"
        "t = rdf.load_recording(sys.argv[1]).view(index='keyframe', contents='/**').select().read_all()\n"
        "print(json.dumps({'rows': t.num_rows, 'columns': t.column_names,"
        " 'skills': [x[0] if x else None for x in t.column('/skill:TextLog:text').to_pylist()]}))\n"
    )
    read = subprocess.run(
        [str(find_lerobot_python()), "-c", check, str(out)], capture_output=True, text=True, check=True
    )
    got = json.loads(read.stdout.strip().splitlines()[-1])
    assert got["rows"] == len(demo.keyframes)
    for column in (
        "/world/gripper:Transform3D:translation",
        "/camera/front:Image:buffer",
        "/gripper_open:Scalars:scalars",
    ):
        assert column in got["columns"]
    assert got["skills"] == [None] + [f"segment {k}: {s}" for k, s in enumerate(demo.skills, 1)]
    # A wrong demo id names some that exist; an existing file or another suffix is refused.
    assert main(["export-rerun", str(small_library), "--demo", "nope", "--out", str(tmp_path / "x.rrd")]) == 2
    assert f"no demo 'nope' in {small_library}; it has {demo.id}" in capsys.readouterr().err
    assert main(["export-rerun", str(small_library), "--demo", demo.id, "--out", str(out)]) == 2
    assert "already exists; give a new file" in capsys.readouterr().err
    assert (
        main(["export-rerun", str(small_library), "--demo", demo.id, "--out", str(tmp_path / "x.mp4")]) == 2
    )
    assert "a Rerun recording's name ends in .rrd" in capsys.readouterr().err
    assert not (tmp_path / "x.rrd").exists()


# -- a recording with no labels ----------------------------------------------------------------
def test_a_dense_recording_gets_the_papers_keyframes_and_proposed_labels(sim_dataset, tmp_path):
    root, episodes = sim_dataset
    report = import_lerobot(root, tmp_path / "lib", LeRobotImportConfig(allow_no_gripper_change=True))
    assert report.ok, report.problems
    assert "rule annotator" in report.label_source
    assert any("action codec: the data's end-effector box" in n for n in report.notes)
    for demo, ep in zip(report.demos, episodes, strict=True):
        frames = [k.frame for k in demo.keyframes[1:]]
        assert len(frames) == len(ep.keyframes), (ep.task, frames, ep.keyframes)
        assert all(abs(a - b) <= 2 for a, b in zip(frames, ep.keyframes, strict=True)), (frames, ep.keyframes)
        assert demo.instruction == ep.instruction
        assert all(s is not None and s.source == "rules" for s in demo.skills)
        assert demo.keyframes[0].scene == {}  # no object positions were given
        assert demo.keyframes[0].images["front"].shape == (64, 64, 3)
    pick = report.demos[0]
    assert tuple(str(s) for s in pick.skills) == episodes[0].labels  # put_block_in_bin, all exact
    with LibraryStore.open(tmp_path / "lib") as store:
        assert store.reviewed_ids() == set()  # proposals until a person reviews them
        assert store.metadata.tasks[pick.task].movable_objects == ("green_block",)


def test_object_positions_from_a_file_go_on_the_first_keyframe(sim_dataset, tmp_path):
    root, _ = sim_dataset
    positions = tmp_path / "objects.json"
    positions.write_text(json.dumps({"0": {"green_block": [0.5, 0.1, 0.02], "bin": [0.4, -0.1, 0.0]}}))
    code = main(
        [
            "import-lerobot",
            str(root),
            "--out",
            str(tmp_path / "lib"),
            "--objects",
            str(positions),
            "--episodes",
            "0",
        ]
    )
    assert code == 0
    demo = load_library(tmp_path / "lib").demos[0]
    assert sorted(demo.keyframes[0].scene) == ["bin", "green_block"]
    assert demo.keyframes[0].scene["green_block"].position == (0.5, 0.1, 0.02)


# -- bad input: a clear error, and no library --------------------------------------------------
def test_an_episode_whose_gripper_never_changes_is_refused_with_the_channel(sim_dataset, tmp_path):
    root, _ = sim_dataset
    one = import_lerobot(root, tmp_path / "lib", LeRobotImportConfig(episodes=(2,)))
    assert one.library is None and len(one.problems) == 1
    assert "episode 2: the gripper channel observation.state[7] never changes" in one.problems[0]
    assert "--allow-no-gripper-change" in one.problems[0]
    assert not (tmp_path / "lib").exists()
    report = import_lerobot(root, tmp_path / "lib", LeRobotImportConfig())
    assert not report.ok and report.library is None
    assert not (tmp_path / "lib").exists()
    good = import_lerobot(root, tmp_path / "lib", LeRobotImportConfig(), skip_bad=True)
    assert len(good.demos) == 2 and len(good.problems) == 1


def test_missing_and_misnamed_keys_name_the_keys_that_are_there(sim_dataset, tmp_path):
    root, _ = sim_dataset
    with pytest.raises(
        LeRobotError, match=r"--state-key 'observation\.nope' is not a feature.*observation\.state"
    ):
        import_lerobot(root, tmp_path / "a", LeRobotImportConfig(state_key="observation.nope"))
    with pytest.raises(
        LeRobotError, match=r"camera key 'observation\.images\.wrist'.*\['observation\.images\.front'\]"
    ):
        import_lerobot(root, tmp_path / "a", LeRobotImportConfig(image_keys=("observation.images.wrist",)))
    with pytest.raises(LeRobotError, match=r"'action' has no element 'grip'; its names are \['x'"):
        import_lerobot(root, tmp_path / "a", LeRobotImportConfig(gripper_key="action:grip"))
    with pytest.raises(
        LeRobotError, match=r"is video of shape \[64, 64, 3\]; it must be a 1-d numeric vector"
    ):
        import_lerobot(root, tmp_path / "a", LeRobotImportConfig(state_key="observation.images.front"))
    assert not (tmp_path / "a").exists()


def test_a_state_without_an_end_effector_pose_says_what_is_needed(sim_dataset, tmp_path):
    root = _copy(sim_dataset[0], tmp_path / "joints_only")
    info = json.loads((root / "meta" / "info.json").read_text())
    names = info["features"]["observation.state"]["names"]
    info["features"]["observation.state"]["names"] = [f"motor_{i}" for i in range(len(names) - 1)] + [
        "gripper"
    ]
    (root / "meta" / "info.json").write_text(json.dumps(info))
    with pytest.raises(LeRobotError, match=r"names no end-effector position \(x, y, z"):
        import_lerobot(root, tmp_path / "lib", LeRobotImportConfig())


def test_a_truncated_video_is_a_clear_error_and_writes_nothing(sim_dataset, tmp_path):
    root = _copy(sim_dataset[0], tmp_path / "broken")
    video = next((root / "videos").rglob("*.mp4"))
    data = video.read_bytes()
    video.write_bytes(data[: len(data) // 3])
    report = import_lerobot(root, tmp_path / "lib", LeRobotImportConfig(allow_no_gripper_change=True))
    assert report.library is None and report.problems, report.summary()
    problem = report.problems[0]
    assert "cannot decode frame" in problem and video.name in problem and "truncated or corrupt" in problem
    assert "Traceback" not in problem
    assert not (tmp_path / "lib").exists()
    assert not list(tmp_path.glob(".lib.partial*"))


@pytest.mark.parametrize(
    ("version", "words"),
    [
        ("v4.0", "a newer format than this release reads; this importer reads format v2.1, v3.0"),
        ("v2.0", "an older format; this importer reads format v2.1, v3.0 .*convert it to v2.1"),
    ],
)
def test_a_dataset_of_another_format_version_names_the_versions_read(sim_dataset, tmp_path, version, words):
    root = _copy(sim_dataset[0], tmp_path / "other")
    info = json.loads((root / "meta" / "info.json").read_text())
    info["codebase_version"] = version
    (root / "meta" / "info.json").write_text(json.dumps(info))
    with pytest.raises(LeRobotError, match=words):
        import_lerobot(root, tmp_path / "lib", LeRobotImportConfig())


def test_cli_errors_are_one_line_and_exit_2(tmp_path, capsys):
    assert main(["import-lerobot", str(tmp_path), "--out", str(tmp_path / "lib")]) == 2
    err = capsys.readouterr().err
    assert "is not a LeRobot dataset: it has no meta/info.json" in err and "Traceback" not in err
    bogus = tmp_path / "no-python"
    assert (
        main(
            [
                "export-lerobot",
                str(shipped_library_path()),
                "--out",
                str(tmp_path / "x"),
                "--lerobot-python",
                str(bogus),
            ]
        )
        == 2
    )
    assert "--lerobot-python names" in capsys.readouterr().err


def test_the_prompt_says_which_object_positions_an_imported_demo_lacks(sim_dataset, tmp_path):
    from dr_core.recompose.prompting.icl import PromptError, PromptExample

    root, _ = sim_dataset
    report = import_lerobot(root, tmp_path / "lib", LeRobotImportConfig(episodes=(0,)))
    demo = report.demos[0]
    codec = load_library(tmp_path / "lib").codec
    with pytest.raises(
        PromptError, match=r"no object positions at its first keyframe.*missing: bin, green_block"
    ):
        PromptExample.from_demo(demo, codec)


# -- labels proposed by a VLM --------------------------------------------------------------------
def _stub_vlm_server():
    """A 7B VLM's stand-in on 127.0.0.1: every segment is answered Reach[<the first object>]."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "lerobot_openai_stub", Path(__file__).resolve().parents[1] / "llm" / "openai_stub.py"
    )
    stub = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(stub)

    def respond(body):
        text = body["messages"][1]["content"][0]["text"]
        first = text.split("Objects in the scene: ")[1].split(",")[0].split("\n")[0]
        return {"body": stub.chat_reply(f"Reach[{first}]", model="Qwen/Qwen2.5-VL-7B-Instruct")}

    return stub.StubServer([], respond=respond)


def test_a_vlm_proposes_labels_from_the_keyframe_images_and_the_instructions_objects(sim_dataset, tmp_path):
    from dr_core.decompose.annotation.rules import noun_phrases
    from dr_core.decompose.annotation.vlm import make_vlm
    from dr_core.workbench.labels import is_proposal

    root, episodes = sim_dataset
    with _stub_vlm_server() as server:
        vlm = make_vlm("openai:Qwen/Qwen2.5-VL-7B-Instruct", server.url)
        report = import_lerobot(
            root, tmp_path / "lib", LeRobotImportConfig(labels="vlm", vlm=vlm, episodes=(0,))
        )
        requests = list(server.requests)
    assert report.ok, report.problems
    assert report.label_source.startswith("proposed by vlm:Qwen/Qwen2.5-VL-7B-Instruct")
    demo = report.demos[0]
    assert len(requests) == demo.num_segments  # one question per segment
    names = sorted(noun_phrases(episodes[0].instruction))  # no positions: the instruction's objects
    user = requests[0]["body"]["messages"][1]["content"]
    assert f"Objects in the scene: {', '.join(names)}" in user[0]["text"]
    assert [part["type"] for part in user] == ["text", "image_url", "image_url"]  # o_k and o_{k+1}
    g = demo.gripper_open
    for k, label in enumerate(demo.skills):
        assert is_proposal(label.source) and label.source == "vlm:Qwen/Qwen2.5-VL-7B-Instruct"
        if g[k] != g[k + 1]:  # the gripper constraints overrule the VLM's Reach
            assert label.verb == ("Grasp" if g[k] else "Release"), (k, str(label))
    with LibraryStore.open(tmp_path / "lib") as store:
        assert store.reviewed_ids() == set()


def test_cli_labels_with_a_local_qwen25vl_and_refuses_vlm_without_a_model(sim_dataset, tmp_path, capsys):
    pytest.importorskip("transformers")
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "lerobot_tiny_models", Path(__file__).resolve().parents[1] / "llm" / "tiny_models.py"
    )
    tiny = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tiny)
    root, _ = sim_dataset
    assert main(["import-lerobot", str(root), "--out", str(tmp_path / "a"), "--labels", "vlm"]) == 2
    assert "labels 'vlm' needs a vision-language model: --vlm transformers-vlm:" in capsys.readouterr().err
    assert (
        main(["import-lerobot", str(root), "--out", str(tmp_path / "a"), "--labels", "vlm", "--vlm", "gpt"])
        == 2
    )
    assert "give transformers-vlm:<local Qwen2.5-VL folder> or openai:<model>" in capsys.readouterr().err
    assert not (tmp_path / "a").exists()
    folder = tiny.build_tiny_qwen25vl(tmp_path / "qwen25vl")  # random weights, the real model code
    argv = ["import-lerobot", str(root), "--out", str(tmp_path / "b"), "--episodes", "0"]
    assert main([*argv, "--labels", "vlm", "--vlm", f"transformers-vlm:{folder}", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["labels"].startswith(f"proposed by vlm:{folder}")
    demo = load_library(tmp_path / "b").demos[0]
    assert {s.source for s in demo.skills} == {f"vlm:{folder}"}


V21 = Path(__file__).resolve().parents[1] / "fixtures" / "lerobot_v21"


def test_a_v21_dataset_is_read_through_lerobots_converter_and_left_as_it_is(tmp_path):
    """tests/fixtures/lerobot_v21 was written by lerobot 0.3.3 (the last release writing v2.1)
    from two expert recordings (scripts/make_lerobot_v21_fixture.py)."""
    expected = json.loads(V21.with_name("lerobot_v21.expected.json").read_text())
    assert json.loads((V21 / "meta" / "info.json").read_text())["codebase_version"] == "v2.1"
    before = sorted((str(p.relative_to(V21)), p.stat().st_size) for p in V21.rglob("*"))
    report = import_lerobot(V21, tmp_path / "lib", LeRobotImportConfig())
    assert report.ok, report.problems
    assert len(report.demos) == len(expected) == 2
    for demo, ep in zip(report.demos, expected, strict=True):
        frames = [k.frame for k in demo.keyframes[1:]]
        assert len(frames) == len(ep["keyframes"]), (frames, ep["keyframes"])
        assert all(abs(a - b) <= 2 for a, b in zip(frames, ep["keyframes"], strict=True))
        assert demo.instruction == ep["instruction"]
        assert [str(s) for s in demo.skills] == ep["labels"]
        assert demo.keyframes[0].images["front"].shape == (64, 64, 3)
    assert sorted((str(p.relative_to(V21)), p.stat().st_size) for p in V21.rglob("*")) == before
