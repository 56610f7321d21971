"""Item 6: a stop that arrives after a move was checked still keeps it from the xArm SDK, and
robot action text with NaN, Infinity or null is the project's error."""

from __future__ import annotations

import random
import threading

import pytest

from dr_core.actions import ActionCodec
from dr_core.exceptions import ActionError
from dr_core.robots import SafetyConfig, StoppedError, XArmConfig, XArmRobot
from dr_core.workbench.robot import parse_actions_text
from tests.robots.conftest import FakeXArmAPI

DOWN = (0.0, 1.0, 0.0, 0.0)
FAST = dict(dry_run=False, settle_s=0.002, poll_s=0.001)


def _armed(api):
    robot = XArmRobot(XArmConfig(ip="192.168.1.185"), SafetyConfig(**FAST), api=api)
    robot.connect()
    robot.arm(confirm=True)
    return robot


def test_a_stop_in_the_widened_window_before_the_sdk_call_wins():
    late = 0
    for i in range(20):
        api = FakeXArmAPI()
        robot = _armed(api)
        guard = robot._guard

        def widened(params, robot=robot, guard=guard):
            guard(params)  # every check passed; now a stop comes in from the dashboard thread
            t = threading.Thread(target=robot.stop, args=("stop button",))
            t.start()
            t.join()

        robot._guard = widened
        sent = robot.send_action(((0.4, 0.05 * (i % 3), 0.2), DOWN, True))
        assert sent.status == "stopped"
        late += "set_position" in api.names()
    assert late == 0, f"{late} of 20 set_position calls went out after stop"


def test_racing_stops_never_follow_a_motion_command():
    rng = random.Random(0)
    for _ in range(20):
        api = FakeXArmAPI()
        robot = _armed(api)
        targets = [((0.4, 0.01 * k, 0.2), DOWN, k % 2 == 0) for k in range(5)]

        def run(robot=robot, targets=targets):
            try:
                robot.execute(targets)
            except StoppedError:
                pass  # a stop before the next move's first check: refused, as it should be

        worker = threading.Thread(target=run)
        worker.start()
        threading.Event().wait(rng.uniform(0, 0.004))
        robot.stop("race")
        worker.join(10)
        names = api.names()
        first_stop = names.index("emergency_stop")
        motion = {"set_position", "set_gripper_position"}
        assert not motion & set(names[first_stop:]), names[first_stop:]


@pytest.mark.parametrize(
    "text",
    ["[[NaN, 0, 0, 0, 0, 0, 1]]", "[[Infinity, 0, 0, 0, 0, 0, 1]]", "[[-Infinity, 0, 0, 0, 0, 0, 1]]",
     "[[null, 0, 0, 0, 0, 0, 1]]", "[[1.5, 0, 0, 0, 0, 0, 1]]", "[[true, 0, 0, 0, 0, 0, 1]]",
     "[[1e400, 0, 0, 0, 0, 0, 1]]", "[" * 50_000, "[[" + "9" * 5000 + ", 0, 0, 0, 0, 0, 1]]"],
)  # fmt: skip
def test_non_integer_action_text_is_an_action_error(text):
    with pytest.raises(ActionError, match="e.g. \\[\\[50, 40, 30, 0, 36, 36, 1\\]\\]"):
        parse_actions_text(text, ActionCodec.rlbench())
