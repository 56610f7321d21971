"""The MuJoCo task environment: RLBench's task API over the embedded Panda tabletop."""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from dataclasses import replace
from functools import lru_cache
from typing import Any

import mujoco
import numpy as np

from dr_core.data.records import Demo, ObjectState, Pose
from dr_core.envs.base import ActionLike, FailureReason, Observation, StepInfo, TaskInfo, as_target
from dr_core.envs.exceptions import EnvError, StateError
from dr_core.envs.mujoco import SUITE_NAME, suite_codec
from dr_core.envs.mujoco.control import ArmController, ControlConfig
from dr_core.envs.mujoco.expert import DOWN_WXYZ, Waypoint
from dr_core.envs.mujoco.render import CameraRenderer
from dr_core.envs.mujoco.scene import CAMERAS, Sim, build_model
from dr_core.envs.mujoco.tasks import Task, get_task_class
from dr_core.exceptions import ActionError

HOME_POSITION = (0.3, 0.0, 0.35)
STATE_VERSION = 1
_SETTLE_TICKS = 10  # 0.2 s of physics after placing objects


@lru_cache(maxsize=1)
def _home_q() -> tuple[float, ...]:
    sim = Sim(build_model([], with_table=False))
    return tuple(ArmController(sim).solve_home(HOME_POSITION, DOWN_WXYZ))


IMAGE_KINDS = ("rgb", "depth", "segmentation")


class MujocoEnv:
    """One task of the suite in its own MuJoCo scene.

    Args:
        task: a registry name (see :func:`dr_core.envs.task_names`) or a :class:`Task`.
        cameras: which of ``front``, ``overhead``, ``left_shoulder``, ``right_shoulder``,
            ``wrist`` (RLBench's five) to render into observations.
        image_size: (width, height) of rendered images.
        render: render images into observations (False: poses only, much faster).
        images: what each camera renders, any of ``rgb``, ``depth``, ``segmentation`` (an
            evaluation whose encoder reads the front RGB alone renders only that).
        control: controller timing and tolerances.
        ik: ``"mink"`` (default) or ``"dls"``.
    """

    suite = SUITE_NAME

    def __init__(
        self,
        task: str | Task,
        *,
        cameras: Sequence[str] = ("front", "wrist"),
        image_size: tuple[int, int] = (128, 128),
        render: bool = True,
        images: Sequence[str] = IMAGE_KINDS,
        control: ControlConfig | None = None,
        ik: str = "mink",
    ):
        self._task = get_task_class(task)() if isinstance(task, str) else task
        self.task: TaskInfo = self._task.info()
        bad = [c for c in cameras if c not in CAMERAS]
        if bad:
            raise EnvError(f"unknown camera(s) {bad}; valid cameras: {', '.join(CAMERAS)}")
        if len(image_size) != 2 or min(image_size) < 8 or max(image_size) > 640:
            raise EnvError(f"image_size is (width, height) with each in 8..640, got {image_size}")
        bad = [k for k in images if k not in IMAGE_KINDS]
        if bad or not images:
            raise EnvError(f"images must name some of {', '.join(IMAGE_KINDS)}, got {list(images)}")
        self.cameras = tuple(cameras)
        self.images = tuple(images)
        self._image_kinds = {k: k in self.images for k in IMAGE_KINDS}  # CameraRenderer.render's flags
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.render_enabled = bool(render)
        self.specs = self._task.object_specs()
        self.sim = Sim(build_model(self.specs), self.specs)
        self.controller = ArmController(self.sim, control, ik=ik)
        self.controller.hooks.append(lambda sim, phase, g: self._task.on_tick(sim, self.task_vars))
        self.codec = suite_codec()
        self.segmentation_names = ("background", "table", "robot", *self.task.objects)
        self._renderer: CameraRenderer | None = None
        self._display: tuple[Any, CameraRenderer] | None = None
        self._fixed_roots = [
            self.sim.model.body(b).name
            for b in range(1, self.sim.model.nbody)
            if self.sim.model.body_parentid[b] == 0
            and self.sim.model.body_jntnum[b] == 0
            and not (self.sim.model.body(b).name or "").startswith(("panda0", "robot"))
        ]
        self.variation = 0
        self.seed: int | None = None
        self.descriptions: list[str] = []
        self.task_vars: dict[str, Any] = {}
        self.last_step_info: StepInfo | None = None
        self.steps_taken = 0
        self._reset_done = False

    # -- rendering --------------------------------------------------------------------------
    def _geom_lookup(self) -> np.ndarray:
        m = self.sim.model
        index = {n: i for i, n in enumerate(self.segmentation_names)}
        lookup = np.zeros(m.ngeom, dtype=np.int32)
        for g in range(m.ngeom):
            if m.geom(g).name in ("table",):
                lookup[g] = index["table"]
                continue
            b = int(m.geom_bodyid[g])
            while b > 0:
                name = m.body(b).name
                if name in index:
                    lookup[g] = index[name]
                    break
                if name.startswith("panda0"):
                    lookup[g] = index["robot"]
                    break
                b = int(m.body_parentid[b])
        return lookup

    def render_display(
        self, cameras: Sequence[str], size: tuple[int, int] = (256, 256)
    ) -> dict[str, np.ndarray]:
        """RGB renders of ``cameras`` at ``size`` for display (the dashboard), independent of the
        observation cameras and their size."""
        bad = [c for c in cameras if c not in CAMERAS]
        if bad:
            raise EnvError(f"unknown camera(s) {bad}; valid cameras: {', '.join(CAMERAS)}")
        key = (tuple(cameras), (int(size[0]), int(size[1])))
        if self._display is None or self._display[0] != key:
            if self._display is not None:
                self._display[1].close()
            self._display = (
                key,
                CameraRenderer(self.sim.model, key[1][0], key[1][1], key[0], self._geom_lookup()),
            )
        out = self._display[1].render(self.sim.data, depth=False, segmentation=False)
        return {c: o.rgb for c, o in out.items()}

    @property
    def renderer(self) -> CameraRenderer:
        if self._renderer is None:
            w, h = self.image_size
            self._renderer = CameraRenderer(self.sim.model, w, h, self.cameras, self._geom_lookup())
        return self._renderer

    # -- observation ------------------------------------------------------------------------
    def scene_state(self) -> dict[str, ObjectState]:
        """Named object poses (the scene state)."""
        return {
            n: ObjectState(position=self.sim.body_pos(n), quat_wxyz=self.sim.body_quat(n))
            for n in self.task.objects
        }

    def observe(self, render: bool | None = None) -> Observation:
        """The current observation; images only if ``render`` (default: the env's setting)."""
        pos, quat = self.sim.ee_pose()
        d = self.sim.data
        cams = (
            self.renderer.render(d, **self._image_kinds)
            if (self.render_enabled if render is None else render)
            else {}
        )
        return Observation(
            gripper_pose=Pose(position=pos, quat_wxyz=quat),
            gripper_open=self.controller.gripper_open,
            joint_positions=tuple(float(v) for v in d.qpos[self.sim.arm_qpos]),
            joint_velocities=tuple(float(v) for v in d.qvel[self.sim.arm_dof]),
            objects=self.scene_state(),
            cameras=cams,
            segmentation_names=self.segmentation_names,
            misc={
                "finger_width": self.sim.finger_width(),
                "time": float(d.time),
                "task_vars": copy.deepcopy(self.task_vars),
            },
        )

    # -- episode ----------------------------------------------------------------------------
    def reset(
        self, seed: int | None = None, variation: int | None = None, state: Mapping[str, Any] | None = None
    ) -> tuple[list[str], Observation]:
        """Start an episode: seeded layout (deterministic in ``seed`` and ``variation``), or the
        exact saved ``state`` of :meth:`get_state`. Returns (instruction variants, observation)."""
        if state is not None:
            self.set_state(state)
            return list(self.descriptions), self.observe()
        n_var = self.task.variation_count
        seed = int(np.random.SeedSequence().entropy % (2**31)) if seed is None else int(seed)
        if variation is None:
            variation = int(np.random.default_rng(seed).integers(n_var))
        if not 0 <= int(variation) < n_var:
            raise EnvError(f"task {self.task.name!r} has variations 0..{n_var - 1}, got {variation}")
        self.seed, self.variation = seed, int(variation)
        m, d = self.sim.model, self.sim.data
        mujoco.mj_resetData(m, d)
        self.controller.set_home(np.array(_home_q()), self.task.initial_gripper_open)
        rng = np.random.default_rng([seed, self.variation])
        self.descriptions = list(self._task.init_episode(self.sim, rng, self.variation))
        mujoco.mj_forward(m, d)
        for _ in range(_SETTLE_TICKS):
            d.ctrl[:7] = self.controller.q_cmd
            mujoco.mj_step(m, d, nstep=self.controller.config.substeps)
        d.time = 0.0
        mujoco.mj_forward(m, d)  # positions of the final state (mj_step leaves them one step behind)
        # The expert's per-episode style (one or two Reach, release height) lives in the task
        # variables, so a restored state replays the same expert.
        style = getattr(self._task, "style", None)
        self.task_vars = {"style": dict(style)} if style else {}
        self._task.on_reset(self.sim, self.task_vars)
        self.last_step_info = None
        self.steps_taken = 0
        self._reset_done = True
        return list(self.descriptions), self.observe()

    def _require_reset(self) -> None:
        if not self._reset_done:
            raise EnvError("call reset() before step(), success() or expert_waypoints()")

    def step(self, action: ActionLike, *, render: bool | None = None) -> tuple[Observation, float, bool]:
        """Move the end effector to the target pose, then set the gripper (MoveArmThenGripper).

        Returns (obs, reward, terminate): reward 1.0 on success; terminate on success or when
        the step failed (``last_step_info.failure`` says why). Positions outside the suite's
        workspace are clipped into it and the clip is reported in ``last_step_info``.
        ``render`` as in :meth:`observe` (False: no images; None: the env's setting).
        """
        self._require_reset()
        try:
            pos, quat, grip = as_target(action)
        except ActionError as e:
            self.last_step_info = StepInfo(ok=False, failure=FailureReason.INVALID_ACTION, message=str(e))
            return self.observe(render), 0.0, True
        target, clipped = self.codec.clip_position(pos)
        target_arr = np.asarray(target)
        self.steps_taken += 1
        t0 = self.sim.data.time
        info = StepInfo(ok=True, ik_solver=self.controller.solver.name)
        if self.controller.pose_differs(target_arr, quat):
            info = self.controller.move_to(target_arr, quat)
        if info.ok:
            self.controller.actuate_gripper(grip)
        self.sim.forward()  # positions of the final state (mj_step leaves them one step behind)
        pe = float(np.linalg.norm(self.sim.ee_pose()[0] - target_arr))
        message = info.message
        if clipped:
            note = (
                f"target {np.round(pos, 3).tolist()} was outside the workspace, "
                f"clipped to {np.round(target, 3).tolist()}"
            )
            message = f"{message}; {note}" if message else note
        self.last_step_info = replace(
            info,
            requested_position=tuple(float(v) for v in pos),
            executed_position=tuple(float(v) for v in target),
            clipped=clipped,
            message=message,
            position_error_m=pe if info.ok else info.position_error_m,
            sim_time_s=float(self.sim.data.time - t0),
        )
        ok = self.success()
        return self.observe(render), float(ok), bool(ok or not info.ok)

    def success(self) -> bool:
        """The task's success predicate on the current state."""
        self._require_reset()
        return bool(self._task.success(self.sim, self.variation, self.task_vars))

    def expert_waypoints(self) -> list[Waypoint]:
        """The scripted expert's plan from the current (initial) state."""
        self._require_reset()
        if hasattr(self._task, "style"):
            self._task.style = dict(self.task_vars.get("style", {}))
        return self._task.expert(self.sim, self.variation)

    def get_demos(
        self, n: int, seed: int = 0, variation: int | None = None, cameras: Sequence[str] = ("front",)
    ) -> list[Demo]:
        """``n`` expert demos, seeds ``seed, seed + 1, ...`` (variations cycle unless given)."""
        from dr_core.envs.demos import collect_demo

        demos = []
        for i in range(n):
            v = variation if variation is not None else i % self.task.variation_count
            demos.append(collect_demo(self, seed=seed + i, variation=v, cameras=cameras).demo)
        return demos

    # -- state ------------------------------------------------------------------------------
    def get_state(self) -> dict[str, Any]:
        """A JSON-ready snapshot that :meth:`reset` (``state=``) restores exactly."""
        self._require_reset()
        m = self.sim.model
        return {
            "version": STATE_VERSION,
            "suite": SUITE_NAME,
            "task": self.task.name,
            "seed": self.seed,
            "variation": self.variation,
            "descriptions": list(self.descriptions),
            "fixed_bodies": {
                n: [*m.body_pos[self.sim.body_id(n)].tolist(), *m.body_quat[self.sim.body_id(n)].tolist()]
                for n in self._fixed_roots
            },
            "physics": self.sim.get_physics_state().tolist(),
            "q_cmd": self.controller.q_cmd.tolist(),
            "gripper_open": self.controller.gripper_open,
            "task_vars": copy.deepcopy(self.task_vars),
            "steps_taken": self.steps_taken,
        }

    def set_state(self, state: Mapping[str, Any]) -> None:
        """Restore a snapshot of :meth:`get_state` (same task)."""
        if not isinstance(state, Mapping) or state.get("version") != STATE_VERSION:
            raise StateError(
                f"not an env state of version {STATE_VERSION}: keys "
                f"{sorted(state) if isinstance(state, Mapping) else type(state).__name__}"
            )
        if state.get("task") != self.task.name:
            raise StateError(f"state is for task {state.get('task')!r}, this env runs {self.task.name!r}")
        m = self.sim.model
        unknown = set(state["fixed_bodies"]) - set(self._fixed_roots)
        if unknown:
            raise StateError(
                f"state names bodies {sorted(unknown)} this scene lacks; it has {self._fixed_roots}"
            )
        for name, pq in state["fixed_bodies"].items():
            bid = self.sim.body_id(name)
            m.body_pos[bid], m.body_quat[bid] = pq[:3], pq[3:]
        self.sim.set_physics_state(np.asarray(state["physics"], dtype=float))
        self.controller.q_cmd = np.asarray(state["q_cmd"], dtype=float)
        self.controller.gripper_open = bool(state["gripper_open"])
        self.seed, self.variation = state.get("seed"), int(state["variation"])
        self.descriptions = list(state["descriptions"])
        self.task_vars = copy.deepcopy(dict(state.get("task_vars", {})))
        self.steps_taken = int(state.get("steps_taken", 0))
        self.last_step_info = None
        self._reset_done = True

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        if self._display is not None:
            self._display[1].close()
            self._display = None

    def __enter__(self) -> MujocoEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
