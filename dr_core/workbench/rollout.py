"""Live rollouts for the dashboard: a background episode, streamed to a viser view.

:class:`RolloutJob` runs :func:`dr_core.rollout.run_episode` in a thread, mirrors the MuJoCo
scene into a shared viser server while the arm moves (through the controller's tick hook),
draws the predicted waypoints and the executed path, and keeps per-step snapshots (joint state
and camera image) so a finished rollout can be replayed with a slider.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dr_core.exceptions import DRError
from dr_core.rollout import EpisodeResult, StepRecord, run_episode

STEP_COLUMNS = ["step", "skill", "action", "executed position", "gripper", "status"]


@dataclass
class Snapshot:
    qpos: np.ndarray
    image: np.ndarray | None
    ee: tuple[float, float, float]


@dataclass
class RolloutJob:
    task: str
    seed: int
    predictor_name: str
    max_steps: int
    variation: int | None = None
    instruction: str = ""
    plan_source: str = ""  # "oracle plan" or "LLM planner" (see plan_source_label)
    stop: threading.Event = field(default_factory=threading.Event)
    steps: list[StepRecord] = field(default_factory=list)
    snapshots: list[Snapshot] = field(default_factory=list)
    result: EpisodeResult | None = None
    error: str = ""
    started: float = field(default_factory=time.time)
    thread: threading.Thread | None = None
    _env: Any = None
    _scene: Any = None

    @property
    def running(self) -> bool:
        return self.thread is not None and self.thread.is_alive()

    def header(self) -> str:
        """The episode's instruction, variation and where its plan comes from."""
        if not self.instruction:
            return ""
        return (
            f"**Instruction:** {self.instruction} · task `{self.task}`, seed {self.seed}, "
            f"variation {self.variation} · plan: **{self.plan_source}**"
        )

    def progress(self) -> str:
        if self.error:
            return f"error: {self.error}"
        if self.result is not None:
            r = self.result
            return f"{'SUCCESS' if r.success else 'FAILED'} ({r.outcome}): {r.reason}"
        return f"running: step {len(self.steps)}/{self.max_steps}, {time.time() - self.started:.0f} s"

    def step_rows(self) -> list[list[Any]]:
        return [
            [
                s.step,
                s.skill,
                str(list(s.action)),
                "({:.3f}, {:.3f}, {:.3f})".format(*s.executed_position),
                "open" if s.gripper_open else "closed",
                s.status,
            ]
            for s in self.steps
        ]

    def images(self) -> list[np.ndarray]:
        return [s.image for s in self.snapshots if s.image is not None]


class RolloutRunner:
    """Owns the viser server and at most one running rollout per browser session."""

    def __init__(self, ws: Any, viser_server: Any = None):
        self.ws = ws
        self.server = viser_server
        self._lock = threading.Lock()
        self._live: RolloutJob | None = None  # the job the shared 3D view shows

    def start(
        self,
        task: str,
        seed: int,
        predictor: str = "recompose",
        ablation: str = "sa-icl",
        max_steps: int | None = None,
        show_demo_paths: bool = False,
        env_backend: str = "mujoco",
        variation: int | None = None,
    ) -> RolloutJob:
        if self.server is not None and self._live is not None and self._live.running:
            # One 3D view serves every browser session: two live rollouts would draw over each other.
            raise DRError(
                f"the 3D view is showing another rollout ({self._live.task}, seed {self._live.seed}); "
                "wait for it to finish or stop it"
            )
        if env_backend == "mujoco":
            env = self.ws.make_env(task, cameras=("front",), image_size=(192, 192))
        else:
            env = self.ws.make_env(task, env_backend)
        mirrored = hasattr(env, "sim")  # only a MuJoCo scene can be mirrored into the 3D view
        try:
            # The episode's instruction and variation, known before it runs: the oracle plan
            # follows the variation, and the tab shows the instruction.
            descriptions, _ = env.reset(seed=seed, variation=variation)
            variation = int(env.get_state().get("variation") or 0)
            # That reset rendered, so this thread holds the renderer's GL context, and an EGL
            # context is current in one thread only: free it; the rollout thread makes its own.
            env.close()
            planner = self.ws.planner(task=task, seed=seed, variation=variation)
            pred = self.ws.predictor(predictor, ablation=ablation, planner=planner)
        except DRError:
            env.close()
            raise
        from dr_core.predictors import plan_source_label

        limit = max_steps or env.task.max_steps
        job = RolloutJob(
            task=task,
            seed=int(seed),
            predictor_name=pred.name,
            max_steps=limit,
            variation=variation,
            instruction=descriptions[0] if descriptions else env.task.description,
            plan_source=plan_source_label(getattr(planner, "source", "planner")),
            _env=env,
        )
        if self.server is not None and mirrored:
            from dr_core.viz import MujocoViserScene

            with self._lock:
                self.server.scene.reset()
                job._scene = MujocoViserScene(self.server, env.sim.model)

        def tick(sim: Any, *_: Any) -> None:
            # Stream poses while the arm moves, at most ~30 updates per second.
            if job._scene is not None and time.perf_counter() - tick.last > 1 / 30:
                tick.last = time.perf_counter()
                job._scene.update(sim.data)

        tick.last = 0.0  # type: ignore[attr-defined]
        if mirrored:
            env.controller.hooks.append(tick)

        def on_decision(decision: Any) -> None:
            if job._scene is None or not decision.actions:
                return
            poses = [self.ws.codec.decode(a)[:2] for a in decision.actions]
            job._scene.show_waypoints(poses)

        def on_step(record: StepRecord, obs: Any) -> None:
            job.steps.append(record)
            image = obs.cameras["front"].rgb if "front" in obs.cameras else None
            job.snapshots.append(
                Snapshot(qpos=env.sim.data.qpos.copy(), image=image, ee=record.executed_position)
            )
            if job._scene is not None:
                job._scene.update(env.sim.data)
                job._scene.show_path([s.ee for s in job.snapshots])

        def work() -> None:
            try:
                job.result = run_episode(
                    env,
                    pred,
                    seed=seed,
                    variation=variation,
                    max_steps=limit,
                    stop=job.stop,
                    on_step=on_step,
                    on_decision=on_decision,
                )
            except DRError as e:
                job.error = str(e)
            except Exception as e:  # noqa: BLE001 - a background thread must report, not die silently
                job.error = f"{type(e).__name__}: {e}"
            finally:
                # The renderer's GL context belongs to this thread: release it here. The model
                # and the snapshots stay for replay.
                env.close()

        if show_demo_paths and job._scene is not None:
            paths = {d.id: [kf.gripper_pose.position for kf in d.keyframes] for d in self.ws.demos()[:5]}
            job._scene.show_demo_paths(paths)
        job.thread = threading.Thread(target=work, name=f"rollout-{task}-{seed}", daemon=True)
        job.thread.start()
        if self.server is not None:
            self._live = job
        return job

    def replay(self, job: RolloutJob, step: int) -> np.ndarray | None:
        """Show step ``step`` (1-based) of a finished rollout in the 3D view; returns its image."""
        if not job.snapshots:
            return None
        i = int(np.clip(step, 1, len(job.snapshots))) - 1
        snap = job.snapshots[i]
        # Only the rollout the shared 3D view shows can be moved there; older ones replay images.
        if job._scene is not None and job._env is not None and job is self._live and snap.qpos.size:
            import mujoco

            with self._lock:
                data = mujoco.MjData(job._env.sim.model)
                data.qpos[:] = snap.qpos
                mujoco.mj_forward(job._env.sim.model, data)
                job._scene.update(data)
        return snap.image
