"""The VLM annotator: request building and reply handling against recorded replies (served by a
real HTTP server on 127.0.0.1), and the transformers path on a tiny random Qwen2.5-VL."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from dr_core.data.records import Demo, Keyframe, ObjectState, Pose
from dr_core.decompose.annotation import SegmentQuery, annotate_demo
from dr_core.decompose.annotation.vlm import VLMAnnotationError, VLMAnnotator
from dr_core.llm import make_llm

TESTS = Path(__file__).resolve().parents[2]
REC = json.loads((TESTS / "fixtures" / "recorded" / "vlm_replies.json").read_text(encoding="utf-8"))


def _helper(name):
    spec = importlib.util.spec_from_file_location(f"vlm_{name}", TESTS / "llm" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture
def server():
    servers = []

    def start(replies):
        s = _helper("openai_stub").StubServer(replies).__enter__()
        servers.append(s)
        return s

    yield start
    for s in servers:
        s.__exit__(None, None, None)


def _kf(frame, open_, seed):
    img = np.random.default_rng(seed).integers(0, 255, (48, 64, 3), dtype=np.uint8)
    return Keyframe(
        frame=frame,
        gripper_pose=Pose(position=(0.2, 0.0, 1.0)),
        gripper_open=open_,
        scene={
            "red_block": ObjectState(position=(0.2, 0.0, 0.78)),
            "plate": ObjectState(position=(0.4, 0.1, 0.76)),
        },
        images={"front": img, "wrist": img[::2, ::2].copy()},
    )


DEMO = Demo(
    id="stack-0",
    task="put_block_on_plate",
    variation=0,
    instruction="put the red block on the plate",
    keyframes=(_kf(0, True, 0), _kf(30, True, 1), _kf(45, False, 2), _kf(90, True, 3)),
)


def _query(k):
    return SegmentQuery(
        demo_id=DEMO.id,
        segment=k,
        instruction=DEMO.instruction,
        start=DEMO.keyframes[k],
        end=DEMO.keyframes[k + 1],
        object_names=("plate", "red_block"),
        movable_objects=("red_block",),
    )


def _vlm(url, **kw):
    return make_llm(
        {"backend": "openai", "model": "Qwen/Qwen2.5-VL-7B-Instruct", "base_url": url, "guided": "off", **kw}
    )


def test_request_carries_both_keyframes_gripper_transition_objects_and_instruction(server):
    s = server([{"body": REC["grasp_prose"]}])
    label = VLMAnnotator(_vlm(s.url)).label_segment(_query(1))
    assert str(label) == "Grasp[red_block]"  # taken out of the prose reply
    system, user = s.requests[0]["body"]["messages"]
    assert "Grasp[obj]" in system["content"] and "Reply with the label alone" in system["content"]
    text, img1, img2 = user["content"]
    assert "Task instruction: put the red block on the plate" in text["text"]
    assert "Objects in the scene: plate, red_block" in text["text"]
    assert "open -> closed (the gripper closes: the label must be Grasp[object])" in text["text"]
    assert "(front camera)" in text["text"]
    assert img1["image_url"]["url"].startswith("data:image/png;base64,")
    assert img1["image_url"]["url"] != img2["image_url"]["url"]  # start and end differ


def test_an_invalid_label_is_retried_with_feedback(server):
    s = server([{"body": REC["unknown_object"]}, {"body": REC["reach"]}])
    assert str(VLMAnnotator(_vlm(s.url)).label_segment(_query(0))) == "Reach[red_block]"
    fb = s.requests[1]["body"]["messages"][-1]["content"]
    assert "['cube'] in Grasp[cube] are not in the scene; scene objects: plate, red_block" in fb


def test_annotate_demo_applies_the_core_rules_after_the_vlm(server):
    # Segment 3 opens the gripper: whatever the VLM says, the rules force Release.
    s = server([{"body": REC["reach"]}, {"body": REC["grasp_prose"]}, {"body": REC["place"]}])
    vlm = VLMAnnotator(_vlm(s.url))
    result = annotate_demo(DEMO, vlm, movable_objects={"red_block"})
    assert [str(x) for x in result.proposed] == [
        "Reach[red_block]",
        "Grasp[red_block]",
        "Place[red_block, plate]",
    ]
    assert [str(x) for x in result.demo.skills] == [
        "Reach[red_block]",
        "Grasp[red_block]",
        "Release[red_block]",
    ]
    assert result.demo.skills[0].source == "vlm:Qwen/Qwen2.5-VL-7B-Instruct"


def test_camera_choice_and_errors(server):
    s = server([{"body": REC["reach"]}])
    VLMAnnotator(_vlm(s.url), camera="wrist").label_segment(_query(0))
    assert "(wrist camera)" in s.requests[0]["body"]["messages"][1]["content"][0]["text"]
    with pytest.raises(
        VLMAnnotationError, match="camera 'overhead' has no image here; cameras: front, wrist"
    ):
        VLMAnnotator(_vlm(s.url), camera="overhead").label_segment(_query(0))
    s2 = server([{"body": REC["unknown_object"]}])
    with pytest.raises(VLMAnnotationError, match="stack-0.*segment 1.*in 2 attempt"):
        VLMAnnotator(_vlm(s2.url, max_attempts=2)).label_segment(_query(0))


def test_transformers_qwen25vl_path_labels_a_segment(tmp_path_factory):
    pytest.importorskip("torch")
    pytest.importorskip("transformers")
    folder = _helper("tiny_models").build_tiny_qwen25vl(tmp_path_factory.mktemp("vlm"))
    vlm = VLMAnnotator(make_llm(f"transformers-vlm:{folder}", device="cpu"))
    label = vlm.label_segment(_query(1))  # a random model, kept in the grammar while decoding
    assert set(label.objects) <= {"plate", "red_block"}
    assert vlm.name == f"vlm:{folder}"
