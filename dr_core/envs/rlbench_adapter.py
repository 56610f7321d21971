"""Our :class:`~dr_core.envs.base.Env` interface over RLBench (CoppeliaSim + PyRep), imported lazily.

Actions are absolute end-effector targets executed with
``MoveArmThenGripper(EndEffectorPoseViaPlanning(), Discrete())``, the mode RoboPrompt and X-ICM
use. Conversions happen here and nowhere else: our ``(position, quat_wxyz, gripper_open)`` becomes
RLBench's ``[x, y, z, qx, qy, qz, qw, gripper]`` and RLBench observations become our typed
:class:`~dr_core.envs.base.Observation` (quat_wxyz, depth in metres, segmentation indices into
named objects, object positions from masks + point clouds). A planning or IK failure ends the
episode (as in X-ICM) and is reported in ``last_step_info``.

RLBench is not on PyPI; :func:`load_rlbench` explains how to install it when it is missing.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from dr_core.actions import quat_wxyz_to_xyzw
from dr_core.data.records import Demo, ImageRef, ObjectState
from dr_core.decompose.importers.rlbench import (
    CAMERAS,
    RLBenchImportConfig,
    camera_near_far,
    demo_from_observations,
    pose_from_rlbench,
)
from dr_core.decompose.importers.rlbench_images import object_positions
from dr_core.envs.agnostos import (
    AGNOSTOS_TASKS,
    agnostos_split,
)
from dr_core.envs.base import (
    ActionLike,
    CameraObs,
    FailureReason,
    Observation,
    StepInfo,
    TaskInfo,
    as_target,
)
from dr_core.envs.exceptions import EnvError, UnknownTaskError

INSTALL_HELP = """\
RLBench is not installed (it is not on PyPI and needs the CoppeliaSim simulator). To install:
  1. CoppeliaSim 4.1.0 (Ubuntu 20.04 build):
       export COPPELIASIM_ROOT=$HOME/CoppeliaSim
       export LD_LIBRARY_PATH=$LD_LIBRARY_PATH:$COPPELIASIM_ROOT
       export QT_QPA_PLATFORM_PLUGIN_PATH=$COPPELIASIM_ROOT
       wget https://downloads.coppeliarobotics.com/V4_1_0/CoppeliaSim_Edu_V4_1_0_Ubuntu20_04.tar.xz
       mkdir -p $COPPELIASIM_ROOT
       tar -xf CoppeliaSim_Edu_V4_1_0_Ubuntu20_04.tar.xz -C $COPPELIASIM_ROOT --strip-components 1
  2. PyRep (from GitHub; the PyPI 'pyrep' is a different package):
       pip install git+https://github.com/stepjam/PyRep.git
  3. RLBench:
       pip install git+https://github.com/stepjam/RLBench.git
Headless machines: run under a virtual X server, e.g. `xvfb-run -a -s "-screen 0 1280x1024x24" dr ...`
(sudo apt-get install xvfb). Reading RLBench demo folders does not need any of this:
use `dr import-rlbench`."""


class RLBenchNotInstalledError(EnvError, ImportError):
    """RLBench (or PyRep / CoppeliaSim under it) cannot be imported; the message says how to install."""


def task_class_name(task: str) -> str:
    """RLBench's class name for a task file name: ``close_jar`` -> ``CloseJar``."""
    return "".join(w[:1].upper() + w[1:] for w in task.split("_"))


# -- lazy import ------------------------------------------------------------------------------
@dataclass(frozen=True)
class RLBenchAPI:
    """The handful of RLBench names the adapter uses, imported on demand."""

    Environment: Any
    ObservationConfig: Any
    MoveArmThenGripper: Any
    EndEffectorPoseViaPlanning: Any
    Discrete: Any
    tasks: Any


def load_rlbench() -> RLBenchAPI:
    """Import RLBench; raise :class:`RLBenchNotInstalledError` with install steps if missing."""
    try:
        env_mod = importlib.import_module("rlbench.environment")
        obs_mod = importlib.import_module("rlbench.observation_config")
        am_mod = importlib.import_module("rlbench.action_modes.action_mode")
        arm_mod = importlib.import_module("rlbench.action_modes.arm_action_modes")
        grip_mod = importlib.import_module("rlbench.action_modes.gripper_action_modes")
        tasks = importlib.import_module("rlbench.tasks")
    except ImportError as e:  # also PyRep's failure to find CoppeliaSim's libraries
        raise RLBenchNotInstalledError(f"{INSTALL_HELP}\n(import failed: {e})") from None
    try:
        return RLBenchAPI(
            Environment=env_mod.Environment,
            ObservationConfig=obs_mod.ObservationConfig,
            MoveArmThenGripper=am_mod.MoveArmThenGripper,
            EndEffectorPoseViaPlanning=arm_mod.EndEffectorPoseViaPlanning,
            Discrete=grip_mod.Discrete,
            tasks=tasks,
        )
    except AttributeError as e:
        raise RLBenchNotInstalledError(
            f"this RLBench is too old for the adapter (needs the 1.2 action-mode API): {e}\n{INSTALL_HELP}"
        ) from None


# -- conversions ------------------------------------------------------------------------------
def to_rlbench_action(action: ActionLike, ignore_collisions: bool | None = None) -> np.ndarray:
    """Our target -> RLBench's ``[x, y, z, qx, qy, qz, qw, gripper(, ignore_collisions)]``.

    The ninth value is only for forks that read it (PerAct's); official RLBench takes eight.
    """
    pos, quat_wxyz, grip = as_target(action)
    values = [*pos, *quat_wxyz_to_xyzw(quat_wxyz), 1.0 if grip else 0.0]
    if ignore_collisions is not None:
        values.append(1.0 if ignore_collisions else 0.0)
    return np.asarray(values, dtype=float)


# Shapes of the robot and the room are not task objects; names as in RLBench's task_design.ttt.
DEFAULT_EXCLUDED_PREFIXES = ("Panda", "ResizableFloor", "Wall", "diningTable", "workspace", "Floor", "Cam")


class HandleNames:
    """Mask handle -> object name: a user map, else a live lookup (PyRep), filtered and cached."""

    def __init__(
        self,
        names: Mapping[int, str] | Callable[[int], str | None] | None = None,
        exclude_prefixes: Sequence[str] = DEFAULT_EXCLUDED_PREFIXES,
    ):
        self._fixed = dict(names) if isinstance(names, Mapping) else None
        self._lookup = names if callable(names) else None
        self._exclude = tuple(exclude_prefixes)
        self._cache: dict[int, str | None] = {}

    def _pyrep_name(self, handle: int) -> str | None:
        try:
            from pyrep.objects.object import Object  # only inside a running RLBench

            return str(Object.get_object_name(int(handle)))
        except Exception:  # no PyRep, or no such handle: leave it unnamed
            return None

    def __call__(self, handle: int) -> str | None:
        if self._fixed is not None:
            return self._fixed.get(int(handle))
        if handle not in self._cache:
            name = self._lookup(handle) if self._lookup else self._pyrep_name(handle)
            if name is not None and name.startswith(self._exclude):
                name = None
            self._cache[handle] = name
        return self._cache[handle]

    def mapping(self, handles: Sequence[int]) -> dict[int, str]:
        return {int(h): n for h in handles if (n := self(int(h))) is not None}


def _mask_ids(mask: Any) -> np.ndarray | None:
    if mask is None:
        return None
    m = np.asarray(mask)
    if m.ndim == 3:  # RGB-coded handles in [0, 1] (masks_as_one_channel=False)
        m = np.rint(m[..., :3] * 255).astype(np.int64)
        return m[..., 0] + m[..., 1] * 256 + m[..., 2] * 65536
    return np.rint(m).astype(np.int64)


def _depth_m(obs: Any, cam: str, depth_in_meters: bool) -> np.ndarray | None:
    d = getattr(obs, f"{cam}_depth", None)
    if d is None:
        return None
    d = np.asarray(d, dtype=float)
    if depth_in_meters:
        return d
    nf = camera_near_far(getattr(obs, "misc", None) or {}, cam)
    return None if nf is None else nf[0] + d * (nf[1] - nf[0])


def from_rlbench_observation(
    obs: Any,
    names: HandleNames,
    cameras: Sequence[str] = CAMERAS,
    depth_in_meters: bool = True,
    min_pixels: int = 5,
) -> Observation:
    """An RLBench ``Observation`` -> our typed :class:`~dr_core.envs.base.Observation`."""
    misc = dict(getattr(obs, "misc", None) or {})
    raw: dict[str, tuple[Any, np.ndarray | None, np.ndarray | None]] = {}
    handles: set[int] = set()
    for cam in cameras:
        rgb = getattr(obs, f"{cam}_rgb", None)
        ids = _mask_ids(getattr(obs, f"{cam}_mask", None))
        depth = _depth_m(obs, cam, depth_in_meters)
        if rgb is None and ids is None and depth is None:
            continue
        raw[cam] = (rgb, depth, ids)
        if ids is not None:
            handles.update(np.unique(ids).tolist())
    id_names = names.mapping(sorted(handles))
    seg_names = ("background", *sorted(set(id_names.values())))
    index = {h: seg_names.index(n) for h, n in id_names.items()}

    cams: dict[str, CameraObs] = {}
    views = []
    for cam, (rgb, depth, ids) in raw.items():
        seg = None
        if ids is not None:
            seg = np.zeros(ids.shape, dtype=np.int32)
            for h, i in index.items():
                seg[ids == h] = i
        cams[cam] = CameraObs(
            rgb=None if rgb is None else np.asarray(rgb, dtype=np.uint8),
            depth=None if depth is None else depth.astype(np.float32),
            segmentation=seg,
        )
        k, t = misc.get(f"{cam}_camera_intrinsics"), misc.get(f"{cam}_camera_extrinsics")
        if depth is not None and ids is not None and k is not None and t is not None:
            views.append((depth, ids, np.asarray(k, dtype=float), np.asarray(t, dtype=float)))
    positions = object_positions(views, id_names, min_pixels) if views else {}
    pose = pose_from_rlbench(obs.gripper_pose)
    jv = getattr(obs, "joint_velocities", None)
    jp = getattr(obs, "joint_positions", None)
    return Observation(
        gripper_pose=pose,
        gripper_open=bool(float(obs.gripper_open) > 0.5),
        joint_positions=() if jp is None else tuple(float(v) for v in np.ravel(jp)),
        joint_velocities=() if jv is None else tuple(float(v) for v in np.ravel(jv)),
        objects={n: ObjectState(position=p) for n, p in positions.items()},
        cameras=cams,
        segmentation_names=seg_names,
        misc=misc,
    )


class _LiveImages:
    """:class:`~dr_core.decompose.importers.rlbench.FrameImages` over in-memory RLBench observations."""

    def __init__(self, observations: Sequence[Any], cameras: Sequence[str], depth_in_meters: bool):
        self._obs = observations
        self._depth_in_meters = depth_in_meters
        first = observations[0] if observations else None
        self._cameras = tuple(
            c
            for c in cameras
            if first is not None
            and any(getattr(first, f"{c}_{k}", None) is not None for k in ("rgb", "depth", "mask"))
        )

    def cameras(self) -> tuple[str, ...]:
        return self._cameras

    def rgb_ref(self, camera: str, frame: int) -> ImageRef | None:
        rgb = getattr(self._obs[frame], f"{camera}_rgb", None)
        return None if rgb is None else np.asarray(rgb, dtype=np.uint8)

    def depth_and_mask(
        self, camera: str, frame: int, misc: Mapping[str, Any]
    ) -> tuple[np.ndarray, np.ndarray] | None:
        obs = self._obs[frame]
        depth = _depth_m(obs, camera, self._depth_in_meters)
        ids = _mask_ids(getattr(obs, f"{camera}_mask", None))
        return None if depth is None or ids is None else (depth, ids)


# -- the env ----------------------------------------------------------------------------------
_PLANNING_ERRORS = ("InvalidActionError", "IKError", "ConfigurationPathError", "ConfigurationError")


@dataclass(frozen=True, kw_only=True)
class RLBenchEnvConfig:
    """How the adapter drives RLBench.

    Args:
        headless: no CoppeliaSim window (still needs an X server: use xvfb-run on servers).
        cameras: cameras to render (RLBench names).
        image_size: (width, height) of every camera.
        object_names: mask handle -> name, or a callable; None looks names up in the running sim.
        exclude_name_prefixes: looked-up names to ignore (robot, floor, walls, table).
        ignore_collisions: append this 9th action value (PerAct-style forks); None: official 8.
        dataset_root: RLBench's dataset_root (for its own stored-demo loading).
    """

    headless: bool = True
    cameras: tuple[str, ...] = CAMERAS
    image_size: tuple[int, int] = (128, 128)
    object_names: Mapping[int, str] | Callable[[int], str | None] | None = None
    exclude_name_prefixes: tuple[str, ...] = DEFAULT_EXCLUDED_PREFIXES
    ignore_collisions: bool | None = None
    dataset_root: str = ""
    max_steps: int = 25
    import_config: RLBenchImportConfig = field(default_factory=RLBenchImportConfig)

    def __post_init__(self) -> None:
        unknown = [c for c in self.cameras if c not in CAMERAS]
        if unknown:
            raise EnvError(f"unknown RLBench camera(s) {unknown}; valid: {', '.join(CAMERAS)}")
        if self.max_steps < 1:
            raise EnvError(f"max_steps must be >= 1, got {self.max_steps}")


class RLBenchEnv:
    """An :class:`~dr_core.envs.base.Env` over one RLBench task (``close()`` shuts CoppeliaSim down)."""

    def __init__(self, task: str, config: RLBenchEnvConfig | None = None, *, api: RLBenchAPI | None = None):
        self.config = config or RLBenchEnvConfig()
        self._api = api or load_rlbench()
        task_cls = getattr(self._api.tasks, task_class_name(task), None)
        if task_cls is None:
            raise UnknownTaskError(
                f"RLBench has no task {task!r} (class {task_class_name(task)} not in rlbench.tasks); "
                f"AGNOSTOS tasks: {', '.join(AGNOSTOS_TASKS)}"
            )
        obs_config = self._api.ObservationConfig()
        obs_config.set_all(True)
        self._depth_in_meters = True
        for cam in CAMERAS:
            cc = getattr(obs_config, f"{cam}_camera", None)
            if cc is None:
                continue
            if cam not in self.config.cameras:
                cc.set_all(False)
                continue
            cc.image_size = tuple(self.config.image_size)
            cc.masks_as_one_channel = True  # masks arrive as handles, not RGB codes
            if hasattr(cc, "depth_in_meters"):
                cc.depth_in_meters = True
            else:  # pragma: no cover - RLBench < 1.1
                self._depth_in_meters = False
        action_mode = self._api.MoveArmThenGripper(
            arm_action_mode=self._api.EndEffectorPoseViaPlanning(), gripper_action_mode=self._api.Discrete()
        )
        self._env = self._api.Environment(
            action_mode,
            dataset_root=self.config.dataset_root,
            obs_config=obs_config,
            headless=self.config.headless,
        )
        self._env.launch()
        self._closed = False
        self._task_env = self._env.get_task(task_cls)
        try:
            split, level = agnostos_split(task)
        except UnknownTaskError:
            split, level = "unseen", None
        self.task = TaskInfo(
            name=task,
            split=split,
            level=level,
            description=f"RLBench task {task}",
            objects=(),  # named from the masks at run time
            movable_objects=(),
            variation_count=int(self._task_env.variation_count()),
            rlbench_name=task,
            max_steps=self.config.max_steps,
        )
        self.last_step_info: StepInfo | None = None
        self._names = HandleNames(self.config.object_names, self.config.exclude_name_prefixes)
        self._last_obs: Observation | None = None
        self._reward = 0.0
        self._variation = 0
        self._seed: int | None = None

    # -- Env interface --------------------------------------------------------------------
    def _convert(self, obs: Any) -> Observation:
        return from_rlbench_observation(
            obs,
            self._names,
            self.config.cameras,
            self._depth_in_meters,
            self.config.import_config.min_object_pixels,
        )

    def reset(
        self, seed: int | None = None, variation: int | None = None, state: Mapping[str, Any] | None = None
    ) -> tuple[list[str], Observation]:
        """Start an episode; ``state={"episode": <folder>}`` (or ``{"rlbench_demo": demo}``) replays a
        stored demo's start with RLBench's ``reset_to_demo`` (the AGNOSTOS test protocol)."""
        self._check_open()
        if seed is not None:
            np.random.seed(seed)  # RLBench samples scenes from numpy's global RNG
        self._seed = seed
        if variation is not None:
            if not 0 <= variation < self.task.variation_count:
                raise EnvError(
                    f"{self.task.name} has variations 0..{self.task.variation_count - 1}, got {variation}"
                )
            self._task_env.set_variation(variation)
            self._variation = variation
        demo = None
        if state:
            if "rlbench_demo" in state:
                demo = state["rlbench_demo"]
            elif "episode" in state:
                from dr_core.decompose.importers.rlbench import LOW_DIM_PICKLE
                from dr_core.decompose.importers.rlbench_pickle import safe_load

                demo = safe_load(Path(state["episode"]) / LOW_DIM_PICKLE)
            else:
                raise EnvError(f"state keys are 'episode' or 'rlbench_demo', got {sorted(state)}")
        if demo is not None:
            descriptions, obs = self._task_env.reset_to_demo(demo)
        else:
            descriptions, obs = self._task_env.reset()
        self._reward = 0.0
        self.last_step_info = None
        self._last_obs = self._convert(obs)
        return list(descriptions), self._last_obs

    def step(self, action: ActionLike, *, render: bool | None = None) -> tuple[Observation, float, bool]:
        """Move to an absolute target; a planning failure ends the episode (reward 0). RLBench
        renders its cameras on every step, so ``render`` changes nothing here."""
        self._check_open()
        if self._last_obs is None:
            raise EnvError("call reset() before step()")
        rl_action = to_rlbench_action(action, self.config.ignore_collisions)
        requested = tuple(float(v) for v in rl_action[:3])
        try:
            obs, reward, terminate = self._task_env.step(rl_action)
        except Exception as e:
            if type(e).__name__ not in _PLANNING_ERRORS:
                raise
            self.last_step_info = StepInfo(
                ok=False,
                failure=FailureReason.UNREACHABLE,
                message=f"RLBench could not reach the target: {type(e).__name__}: {e}",
                requested_position=requested,  # type: ignore[arg-type]
            )
            return self._last_obs, 0.0, True
        self._last_obs = self._convert(obs)
        self._reward = float(reward)
        executed = self._last_obs.gripper_pose.position
        self.last_step_info = StepInfo(
            ok=True,
            requested_position=requested,  # type: ignore[arg-type]
            executed_position=executed,
            position_error_m=float(np.linalg.norm(np.subtract(executed, requested))),
        )
        return self._last_obs, self._reward, bool(terminate)

    def success(self) -> bool:
        """Success as the AGNOSTOS protocol counts it: the last reward is >= 1."""
        return self._reward >= 1.0

    def get_demos(self, n: int, seed: int = 0) -> list[Demo]:
        """``n`` live demos from RLBench's planner, as library records (images in memory)."""
        self._check_open()
        if n < 1:
            raise EnvError(f"n must be >= 1, got {n}")
        np.random.seed(seed)
        descriptions, _ = self._task_env.reset()
        raw = self._task_env.get_demos(n, live_demos=True)
        out = []
        for i, demo in enumerate(raw):
            observations = list(demo)
            record, _warnings = demo_from_observations(
                observations,
                _LiveImages(observations, self.config.cameras, self._depth_in_meters),
                demo_id=f"rlbench-{self.task.name}-var{self._variation}-seed{seed}-{i}",
                task=self.task.name,
                variation=self._variation,
                instruction=descriptions[0] if descriptions else self.task.name.replace("_", " "),
                config=_with_names(self.config.import_config, self._names, observations),
            )
            out.append(record)
        return out

    def get_state(self) -> dict[str, Any]:
        return {"task": self.task.name, "variation": self._variation, "seed": self._seed}

    def close(self) -> None:
        if not self._closed:
            self._env.shutdown()
            self._closed = True

    def __enter__(self) -> RLBenchEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _check_open(self) -> None:
        if self._closed:
            raise EnvError("this RLBench env is closed; make a new one")


def _with_names(
    cfg: RLBenchImportConfig, names: HandleNames, observations: Sequence[Any]
) -> RLBenchImportConfig:
    handles: set[int] = set()
    for cam in CAMERAS:
        ids = _mask_ids(getattr(observations[0], f"{cam}_mask", None)) if observations else None
        if ids is not None:
            handles.update(np.unique(ids).tolist())
    return replace(cfg, object_names=names.mapping(sorted(handles)))


def make_rlbench_env(task: str, **config: Any) -> RLBenchEnv:
    """``RLBenchEnv(task, RLBenchEnvConfig(**config))``."""
    return RLBenchEnv(task, RLBenchEnvConfig(**config))
