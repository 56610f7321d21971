"""Environments: the embedded MuJoCo suite (default) behind an RLBench-like interface.

``make_env(task_name, ...)`` builds a task environment; ``task_names(split)`` and
``list_tasks(split)`` read the registry (split: seen, unseen, unseen_l1, unseen_l2, unseen_l3, all;
unseen is Levels 1 and 2, as AGNOSTOS) without importing mujoco.
"""

from __future__ import annotations

from typing import Any

from dr_core.envs.base import (
    CameraObs,
    Env,
    FailureReason,
    Observation,
    StepInfo,
    TaskInfo,
    as_target,
)
from dr_core.envs.exceptions import (
    DemoError,
    EnvError,
    ExpertError,
    RenderError,
    SceneError,
    StateError,
    UnknownTaskError,
)
from dr_core.envs.mujoco.tasks import (
    SPLITS,
    list_tasks,
    menu_task_names,
    resolve_tasks,
    task_info,
    task_names,
)

BACKENDS = ("mujoco", "rlbench")


def make_env(task_name: str, backend: str = "mujoco", **kwargs: Any) -> Env:
    """An environment for ``task_name``.

    Keyword arguments go to the backend: for ``mujoco`` see
    :class:`dr_core.envs.mujoco.env.MujocoEnv` (cameras, image_size, render, control, ik); for
    ``rlbench`` see :class:`dr_core.envs.rlbench_adapter.RLBenchEnvConfig`.
    Unknown task names raise :class:`UnknownTaskError` listing the valid ones.
    """
    if backend not in BACKENDS:
        raise EnvError(f"unknown env backend {backend!r}; valid: {', '.join(BACKENDS)}")
    if backend == "rlbench":
        # RLBench (CoppeliaSim) is an optional, manual install; a missing one says how to get it.
        from dr_core.envs.rlbench_adapter import make_rlbench_env

        return make_rlbench_env(task_name, **kwargs)
    task_info(task_name)  # validate the name before importing mujoco
    try:
        from dr_core.envs.mujoco.env import MujocoEnv
    except ImportError as e:
        raise EnvError(
            f"the MuJoCo suite needs the sim extra ({e}); install it with: pip install "
            "'decompose-recompose[sim]'"
        ) from e
    return MujocoEnv(task_name, **kwargs)


__all__ = [
    "BACKENDS",
    "SPLITS",
    "CameraObs",
    "DemoError",
    "Env",
    "EnvError",
    "ExpertError",
    "FailureReason",
    "Observation",
    "RenderError",
    "SceneError",
    "StateError",
    "StepInfo",
    "TaskInfo",
    "UnknownTaskError",
    "as_target",
    "list_tasks",
    "menu_task_names",
    "resolve_tasks",
    "make_env",
    "task_info",
    "task_names",
]
