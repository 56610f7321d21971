"""Expert demonstrations: run the scripted expert, record the dense trajectory, pick keyframes
with :func:`dr_core.decompose.keyframes.discover_keyframes`, and build :class:`Demo` records.

Sampling the dense trajectory
    Frames are sampled every ``record_every`` control ticks while the arm moves (some joint
    faster than the stop threshold). When the arm has settled at a target the recorder keeps two
    frames (the stop and a short pause), and it keeps the first and last frame of each gripper
    change. Other rest frames carry no information and would only re-trigger the stop rule, so
    each expert waypoint yields exactly one keyframe: a move ends in a stop, a gripper change is
    a gripper-state change.
    :func:`collect_demo` checks that and raises :class:`DemoError` otherwise.

Keyframe k >= 1 holds action a_k: the measured end-effector pose and gripper state there,
encoded with the suite's codec (every expert pose must encode without clipping).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from dr_core.actions import ActionCodec
from dr_core.data.records import Demo, Keyframe
from dr_core.data.store.layout import DISPLAY_SUFFIX
from dr_core.decompose.keyframes import discover_keyframes
from dr_core.envs.exceptions import DemoError, ExpertError

STOP_ATOL = 0.1  # the keyframe rule's joint-velocity threshold (rad/s)


@dataclass
class DenseTrajectory:
    """The sampled dense trajectory of one episode."""

    states: list[np.ndarray] = field(default_factory=list)  # physics state per frame
    gripper_open: list[bool] = field(default_factory=list)
    joint_velocities: list[np.ndarray] = field(default_factory=list)
    step_of_frame: list[int] = field(default_factory=list)  # which env step produced the frame

    def __len__(self) -> int:
        return len(self.states)


class DenseRecorder:
    """A controller tick hook that samples frames as described in the module docstring."""

    def __init__(self, record_every: int = 2):
        if record_every < 1:
            raise ValueError(f"record_every must be >= 1, got {record_every}")
        self.record_every = record_every
        self.traj = DenseTrajectory()
        self.step = 0
        self._tick = 0

    def begin_step(self, step: int) -> None:
        self.step = step

    def record(self, sim: Any, gripper_open: bool) -> None:
        self.traj.states.append(sim.get_physics_state())
        self.traj.gripper_open.append(bool(gripper_open))
        self.traj.joint_velocities.append(sim.data.qvel[sim.arm_dof].copy())
        self.traj.step_of_frame.append(self.step)

    def __call__(self, sim: Any, phase: str, gripper_open: bool) -> None:
        if phase in ("gripper_start", "gripper_end"):
            self.record(sim, gripper_open)
        elif phase == "arrived":
            # The stop and a short pause: the stop rule fires once, on the first of the two.
            self.record(sim, gripper_open)
            self.record(sim, gripper_open)
        elif phase in ("move", "settle"):
            self._tick += 1
            moving = not bool(np.all(np.abs(sim.data.qvel[sim.arm_dof]) <= STOP_ATOL))
            if moving and self._tick % self.record_every == 0:
                self.record(sim, gripper_open)


@dataclass(frozen=True, kw_only=True)
class DemoRecording:
    """A demo plus what produced it (for storage and replay)."""

    demo: Demo
    seed: int
    variation: int
    initial_state: dict[str, Any]
    dense_frames: int
    keyframe_frames: tuple[int, ...]
    descriptions: tuple[str, ...]
    # The sampled physics states, for a dense export; not part of the record's identity.
    trajectory: DenseTrajectory | None = field(default=None, compare=False, repr=False)


def collect_demo(
    env: Any,
    seed: int,
    variation: int | None = None,
    cameras: Sequence[str] = ("front",),
    demo_id: str | None = None,
    codec: ActionCodec | None = None,
    record_every: int = 2,
    display_cameras: Sequence[str] = (),
    display_size: tuple[int, int] = (256, 256),
) -> DemoRecording:
    """Run the expert on episode ``seed`` of ``env``'s task and return the demo.

    ``cameras`` are stored at the env's image size (what phi_vis reads); ``display_cameras``
    are rendered again at ``display_size`` for the dashboard.

    Raises :class:`ExpertError` if the expert fails (a step fails or the task is not solved),
    :class:`DemoError` if the keyframes do not match the expert's waypoints or an action would
    clip in the codec.
    """
    codec = codec or env.codec
    descriptions, _ = env.reset(seed=seed, variation=variation)
    initial_state = env.get_state()
    waypoints = env.expert_waypoints()
    recorder = DenseRecorder(record_every)
    recorder.record(env.sim, env.controller.gripper_open)  # frame 0: o_0
    env.controller.hooks.append(recorder)
    try:
        for i, wp in enumerate(waypoints):
            recorder.begin_step(i + 1)
            env.step(wp.as_action())
            info = env.last_step_info
            if not info.ok:
                raise ExpertError(
                    f"{env.task.name} seed {seed}: expert step {i + 1}/{len(waypoints)} ({wp.note}) failed: "
                    f"{info.failure.value}: {info.message}"
                )
    finally:
        env.controller.hooks.remove(recorder)
    if not env.success():
        raise ExpertError(
            f"{env.task.name} seed {seed}: the expert ran all {len(waypoints)} steps but the task "
            "is not solved"
        )
    traj = recorder.traj
    final_state = env.get_state()
    kf = discover_keyframes(np.array(traj.gripper_open), np.array(traj.joint_velocities))
    steps = [traj.step_of_frame[i] for i in kf]
    if steps != list(range(1, len(waypoints) + 1)):
        raise DemoError(
            f"{env.task.name} seed {seed}: keyframes {kf} come from steps {steps}, expected one per "
            f"expert waypoint 1..{len(waypoints)} ({len(traj)} dense frames)"
        )
    frames = [0, *kf]
    keyframes: list[Keyframe] = []
    try:
        for k, frame in enumerate(frames):
            env.sim.set_physics_state(traj.states[frame])
            env.controller.gripper_open = traj.gripper_open[frame]
            obs = env.observe(render=bool(cameras))
            action = None
            if k > 0:
                pos, quat = obs.gripper_pose.position, obs.gripper_pose.quat_wxyz
                if not codec.is_inside(pos):
                    raise DemoError(
                        f"{env.task.name} seed {seed}: keyframe {k} pose "
                        f"{np.round(pos, 3).tolist()} lies outside "
                        f"the codec workspace {codec.bounds_min.tolist()}..{codec.bounds_max.tolist()}"
                    )
                action = codec.encode_action(pos, quat, obs.gripper_open)
            record = obs.to_keyframe(frame, action=action, cameras=cameras)
            if display_cameras:  # larger renders for the dashboard, stored as <camera>_display
                shown = env.render_display(display_cameras, display_size)
                images = {**record.images, **{f"{c}{DISPLAY_SUFFIX}": im for c, im in shown.items()}}
                record = replace(record, images=images)
            keyframes.append(record)
    finally:
        env.set_state(final_state)
    demo = Demo(
        id=demo_id or f"{env.task.name}-s{seed:05d}",
        task=env.task.name,
        variation=env.variation,
        instruction=descriptions[0],
        keyframes=tuple(keyframes),
    )
    return DemoRecording(
        demo=demo,
        seed=seed,
        variation=env.variation,
        initial_state=initial_state,
        dense_frames=len(traj),
        keyframe_frames=tuple(kf),
        descriptions=tuple(descriptions),
        trajectory=traj,
    )
