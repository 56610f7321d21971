"""Keyframe discovery on synthetic trajectories with hand-worked answers."""

from __future__ import annotations

import numpy as np
import pytest

from dr_core.decompose.keyframes import discover_keyframes
from dr_core.exceptions import KeyframeError


def vel(moving):
    """(T, 7) joint velocities: 1.0 where moving, 0.0 where still."""
    return np.repeat(np.asarray(moving, dtype=float)[:, None], 7, axis=1)


def test_motion_stop_and_last_frame():
    # Still at 4 and 5: the stop fires at 4 and re-arms the buffer, so 5 is not a second stop.
    assert discover_keyframes([True] * 10, vel([1, 1, 1, 1, 0, 0, 1, 1, 1, 1])) == [4, 9]


def test_gripper_change_is_the_first_frame_with_the_new_state():
    assert discover_keyframes([1, 1, 1, 0, 0, 0, 0, 0], vel([1] * 8)) == [3, 7]


def test_stop_next_to_a_gripper_change_does_not_count():
    # Frames 3 and 4 are still, but the gripper changes between them: only the change counts.
    g = [1, 1, 1, 1, 0, 0, 0, 0, 0, 0]
    assert discover_keyframes(g, vel([1, 1, 1, 0, 0, 1, 1, 1, 1, 1])) == [4, 9]


def test_adjacent_last_two_keyframes_drop_the_second_to_last():
    assert discover_keyframes([1, 1, 1, 1, 0, 0], vel([1] * 6)) == [5]


def test_stop_buffer_spaces_out_stops():
    # Still throughout: stops at 0 (not a keyframe), 5 (after 4 buffer frames), then 10 is the
    # second-to-last frame and cannot stop; 11 is the end.
    assert discover_keyframes([True] * 12, vel([0] * 12)) == [5, 11]
    assert discover_keyframes([True] * 12, vel([0] * 12), stop_buffer=2) == [3, 6, 9, 11]


def test_no_wrap_around_at_the_start():
    # The original reads demo[i - 2] at i = 1 as the *last* frame (closed here) and so misses
    # the stop at frame 1; frames before the start are the first frame's state here.
    g = [1] * 7 + [0]
    assert discover_keyframes(g, vel([1, 0, 1, 1, 1, 1, 1, 1])) == [1, 7]


def test_open_amounts_threshold_at_half():
    g = [1.0, 0.9, 0.8, 0.3, 0.1, 0.0, 0.0, 0.0]
    assert discover_keyframes(g, vel([1] * 8)) == [3, 7]


def test_velocity_tolerance():
    v = vel([1] * 8)
    v[3] = 0.09  # every joint within atol = 0.1
    assert discover_keyframes([True] * 8, v) == [3, 7]
    assert discover_keyframes([True] * 8, v, stop_atol=0.05) == [7]


def test_typical_pick_and_place_gives_a_few_keyframes():
    # 150 frames: move, stop, close, move, stop, open, move.
    moving = np.ones(150)
    moving[[40, 41, 90, 91, 130, 131]] = 0
    g = np.ones(150, dtype=bool)
    g[60:110] = False
    kf = discover_keyframes(g, vel(moving))
    assert kf == [40, 60, 90, 110, 130, 149]


def test_edge_cases_and_bad_input():
    assert discover_keyframes([], np.zeros((0, 7))) == []
    assert discover_keyframes([True], vel([0])) == []
    assert discover_keyframes([True, True], vel([1, 1])) == [1]
    with pytest.raises(KeyframeError, match="same T"):
        discover_keyframes([True] * 3, np.zeros((4, 7)))
