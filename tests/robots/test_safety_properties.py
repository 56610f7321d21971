"""Property tests: whatever the LLM predicts, no command outside the workspace box, and no speed
or acceleration above the caps, ever reaches the xArm SDK."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dr_core.actions import ActionCodec
from dr_core.robots import SafetyConfig, XArmConfig, XArmRobot
from dr_core.robots.safety import clip_to_workspace

CODEC = ActionCodec.rlbench()  # RLBench bounds: much larger than the table box, so most targets clip
discrete_actions = st.tuples(*[st.integers(0, 99)] * 3, *[st.integers(0, 71)] * 3, st.integers(0, 1))
coords = st.floats(-5.0, 5.0, allow_nan=False, allow_infinity=False)
raw_poses = st.tuples(
    st.tuples(coords, coords, coords),
    st.tuples(*[st.floats(-1, 1, allow_nan=False)] * 4).filter(lambda q: np.linalg.norm(q) > 1e-3),
    st.booleans(),
)
boxes = st.tuples(
    st.tuples(st.floats(0.1, 0.3), st.floats(-0.4, -0.1), st.floats(0.0, 0.1)),
    st.tuples(st.floats(0.35, 0.7), st.floats(0.1, 0.4), st.floats(0.15, 0.5)),
)
caps = st.tuples(st.floats(0.005, 1.0), st.floats(0.01, 50.0))


def _robot(fake_api_class, box, cap, config_speed=0.25, config_acc=2.0):
    api = fake_api_class()
    safety = SafetyConfig(
        workspace_min=box[0], workspace_max=box[1], max_speed_m_s=cap[0], max_acc_m_s2=cap[1],
        dry_run=False, settle_s=1e-4, poll_s=1e-4,
    )  # fmt: skip
    robot = XArmRobot(XArmConfig(ip="x", speed_m_s=config_speed, acc_m_s2=config_acc), safety, api=api)
    robot.connect()
    robot.arm(confirm=True)
    return robot, api, safety


def _check_everything_sent(api, safety: SafetyConfig) -> int:
    lo, hi = np.array(safety.workspace_min) * 1000, np.array(safety.workspace_max) * 1000
    n = 0
    for name, p in api.calls:
        if name != "set_position":
            continue
        n += 1
        xyz = np.array([p["x"], p["y"], p["z"]])
        assert np.all(xyz >= lo) and np.all(xyz <= hi), (xyz, lo, hi)
        assert p["speed"] <= safety.max_speed_m_s * 1000 + 1e-9
        assert p["mvacc"] <= safety.max_acc_m_s2 * 1000 + 1e-9
    return n


@settings(
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(st.lists(discrete_actions, min_size=1, max_size=6), boxes, caps)
def test_predicted_7int_actions_never_leave_the_box(fake_api_class, actions, box, cap):
    robot, api, safety = _robot(fake_api_class, box, cap)
    for a in actions:
        sent = robot.send_action(CODEC.decode_action(a))
        requested = np.array(CODEC.decode(a)[0])
        outside = bool(np.any(requested < safety.workspace_min) or np.any(requested > safety.workspace_max))
        assert sent.clipped == outside  # every clip is reported
        assert np.all(np.array(sent.position) >= safety.workspace_min)
        assert np.all(np.array(sent.position) <= safety.workspace_max)
    assert _check_everything_sent(api, safety) == len(actions)


@settings(
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(st.lists(raw_poses, min_size=1, max_size=6), boxes, caps)
def test_raw_poses_never_leave_the_box(fake_api_class, poses, box, cap):
    robot, api, safety = _robot(fake_api_class, box, cap)
    for pose in poses:
        robot.send_action(pose)
    assert _check_everything_sent(api, safety) == len(poses)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(discrete_actions, min_size=1, max_size=5))
def test_dry_run_sends_nothing_whatever_the_actions(fake_api_class, write_calls, actions):
    api = fake_api_class()
    robot = XArmRobot(XArmConfig(ip="x"), SafetyConfig(), api=api)  # dry run by default
    robot.connect()
    robot.arm(confirm=True)
    for a in actions:
        assert robot.send_action(CODEC.decode_action(a)).status == "dry_run"
    assert not [c for c in api.calls if c[0] in write_calls]


@given(st.tuples(coords, coords, coords))
def test_clip_is_idempotent_and_inside(p):
    safety = SafetyConfig()
    c = clip_to_workspace(p, safety)
    assert np.all(np.array(c.position) >= safety.workspace_min) and np.all(
        np.array(c.position) <= safety.workspace_max
    )
    assert clip_to_workspace(c.position, safety).axes == ()
    assert c.clipped == (tuple(p) != c.position)
