"""Live rollouts for the dashboard: a background episode, played in real time in a viser view.

:class:`RolloutJob` runs :func:`dr_core.rollout.run_episode` in a thread. On the MuJoCo suite a
:class:`~dr_core.rollout.TrajectoryRecorder` samples the executed motion in sim time, and a
:class:`~dr_core.viz.player.Playback` shows it at 1x real time (0.25x-4x, pause, seek), so an
episode computed in two seconds is still watched at its true speed; the outcome is told when the
playback reaches it. A finished run is saved as a recording (``<library>/recordings/*.npz``)
that any session can replay later in the same view.

One viser server serves every browser session: the view says which run it shows, and each tab
says when that run is another session's.
"""

from __future__ import annotations

import itertools
import re
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dr_core.exceptions import DRError
from dr_core.rollout import EpisodeResult, RecordedTrajectory, StepRecord, TrajectoryRecorder, run_episode

STEP_COLUMNS = ["step", "skill", "action", "executed position", "gripper", "status"]
RECORDINGS_DIR = "recordings"  # under the library folder (always a data root)
AUTOPLAY_S = 3.0  # a live run nobody polls starts playing after this long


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
    run_id: int = 0
    stop: threading.Event = field(default_factory=threading.Event)
    steps: list[StepRecord] = field(default_factory=list)
    snapshots: list[Snapshot] = field(default_factory=list)
    result: EpisodeResult | None = None
    error: str = ""
    started: float = field(default_factory=time.time)
    thread: threading.Thread | None = None
    recorder: TrajectoryRecorder | None = None  # the executed motion in sim time (MuJoCo only)
    playback: Any = None  # dr_core.viz.player.Playback while this run owns or owned the 3D view
    recording: Path | None = None  # where the finished run was saved
    replay_of: str = ""  # a replayed recording's file name (no episode runs)
    replay_meta: dict[str, Any] = field(default_factory=dict)
    decision_poses: list[list[tuple[Any, Any]]] = field(default_factory=list)
    _env: Any = None
    _llms: tuple[Any, ...] = ()  # the clients Stop cancels (the predictor's, the planner's)
    _drawn_step: int | None = None
    _scene: Any = None

    @property
    def running(self) -> bool:
        return self.thread is not None and self.thread.is_alive()

    @property
    def playing(self) -> bool:
        """The 3D view is still playing this run (it may have finished computing)."""
        return self.playback is not None and not self.playback.done

    @property
    def active(self) -> bool:
        return self.running or self.playing

    @property
    def label(self) -> str:
        return f"run #{self.run_id} ({self.task}, seed {self.seed})"

    def header(self) -> str:
        """The episode's instruction, variation and where its plan comes from."""
        if not self.instruction:
            return ""
        if self.replay_of:
            return f"**Instruction:** {self.instruction} · replaying recording `{self.replay_of}`"
        return (
            f"**Instruction:** {self.instruction} · task `{self.task}`, seed {self.seed}, "
            f"variation {self.variation} · plan: **{self.plan_source}**"
        )

    def watch(self) -> None:
        """Someone is watching: start the playback (idempotent)."""
        if self.playback is not None and self.playback.started_wall is None:
            self.playback.start()

    def sim_time_s(self) -> float:
        return self.recorder.duration_s if self.recorder is not None else 0.0

    def shown_step(self) -> int:
        """How many steps the viewer has seen: the playback's step, else every computed one."""
        if self.playback is not None and not self.playback.done:
            return self.playback.step()
        return len(self.steps) if not self.replay_of else int(self.replay_meta.get("steps", 0))

    def outcome(self) -> str:
        if self.replay_of:
            m = self.replay_meta
            return f"{m.get('verdict', 'FAILED')} ({m.get('outcome', '?')}): {m.get('reason', '')}"
        r = self.result
        if r is None:
            return ""
        verdict = "SUCCESS" if r.success else "STOPPED" if r.outcome == "stopped" else "FAILED"
        return f"{verdict} ({r.outcome}): {r.reason}"

    def progress(self) -> str:
        if self.error:
            return f"error: {self.error}"
        pb = self.playback
        if self.stop.is_set() and self.running:
            return "stopping… (the LLM request in flight is cancelled; no further action runs)"
        if pb is not None and not pb.done:
            state = "paused" if pb.paused else "playing"
            total = "" if self.recorder is None or not self.recorder.finished else f" of {pb.duration_s:.1f}"
            prefix = "replay: " if self.replay_of else "running: "
            return (
                f"{prefix}step {self.shown_step()}/{self.max_steps} · {state} {pb.speed:g}× · "
                f"{pb.position:.1f}{total} s sim time"
            )
        if self.result is not None or self.replay_of:
            text = ("REPLAY " if self.replay_of else "") + self.outcome()
            if pb is not None and pb.played_wall_s is not None and pb.duration_s > 0:
                text += f" · sim time {pb.duration_s:.1f} s, played in {pb.played_wall_s:.1f} s"
            if self.recording is not None and not self.replay_of:
                text += f" · recorded to {self.recording.name}"
            return text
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
            for s in self.steps[: self.shown_step()]
        ]

    def images(self) -> list[np.ndarray]:
        return [s.image for s in self.snapshots[: self.shown_step()] if s.image is not None]

    def overlay(self) -> str:
        """What the 3D view prints over the scene: which run, its instruction, where it is, how it ended."""
        pb = self.playback
        where = f"step {pb.step()}/{self.max_steps} · {pb.position:.1f} s · {pb.speed:g}×" if pb else ""
        if pb is not None and pb.paused and not pb.done:
            where += " · paused"
        head = f"**{'Replay of ' + self.replay_of if self.replay_of else self.label.capitalize()}**"
        lines = [head, f"*{self.instruction}*", where]
        if pb is not None and pb.done and (self.result is not None or self.replay_of):
            lines.append(f"**{self.outcome()}**")
        elif self.stop.is_set():
            lines.append("**stopping…**")
        return "  \n".join(x for x in lines if x)


class RolloutRunner:
    """Owns the viser server and the runs the browser sessions start (one per session)."""

    def __init__(self, ws: Any, viser_server: Any = None, recordings_dir: str | Path | None = None):
        self.ws = ws
        self.server = viser_server
        self.recordings_dir = Path(recordings_dir) if recordings_dir else Path(ws.root) / RECORDINGS_DIR
        self._lock = threading.Lock()
        self._live: RolloutJob | None = None  # the job the shared 3D view shows
        self._ids = itertools.count(1)
        self._overlay: Any = None
        if self.server is not None:
            from dr_core.viz.scene import WORKSPACE_HI, WORKSPACE_LO, frame_camera

            frame_camera(self.server, WORKSPACE_LO, WORKSPACE_HI)  # before any browser connects
            self._overlay = self.server.gui.add_markdown("**No run yet** — press Run in the Rollout tab")

    # -- the shared view -----------------------------------------------------------------------
    @property
    def live(self) -> RolloutJob | None:
        return self._live

    def live_scene(self) -> Any:
        return self._live._scene if self._live is not None else None

    def view_note(self, job: RolloutJob | None) -> str:
        """Whose run the shared 3D view shows, as seen from the session holding ``job``."""
        live = self._live
        if self.server is None or live is None:
            return ""
        if live is job:
            return f"3D view: this session's {live.label}"
        state = "running" if live.active else "finished"
        return f"**The 3D view is watching {live.label} of another session** ({state}); Run takes it over."

    def _take_view(self, job: RolloutJob) -> None:
        """Make ``job`` the one the 3D view shows (a running episode of another session keeps it)."""
        if self.server is None:
            return
        old = self._live
        if old is not None and old is not job and old.running:
            raise DRError(
                f"the 3D view is showing another rollout ({old.task}, seed {old.seed}, {old.label}); "
                "wait for it to finish or stop it"
            )
        if old is not None and old.playback is not None and old is not job:
            old.playback.halt()  # its session keeps the text and images; the view is the new run's
        self._live = job

    def _render(self, job: RolloutJob, frames: Any, i: int) -> None:
        """Show frame ``i`` of ``job`` in the 3D view, if the view is still ``job``'s."""
        if job is not self._live or job._scene is None:
            return
        with self._lock:
            job._scene.update_poses(frames.body_pos[i], frames.body_quat[i])
            step = int(frames.steps[i])
            if step != job._drawn_step:
                job._drawn_step = step
                job._scene.show_path(list(frames.ee[: max(0, step - 1)]))  # the steps done so far
                decisions = (
                    job.replay_meta.get("step_decisions", [])
                    if job.replay_of
                    else [s.decision for s in job.steps]
                )
                d = decisions[step - 1] if 0 < step <= len(decisions) else 0
                if d < len(job.decision_poses):
                    job._scene.show_waypoints(job.decision_poses[d])
            if self._overlay is not None:
                self._overlay.content = job.overlay()

    def _new_scene(self, job: RolloutJob, model: Any) -> None:
        from dr_core.viz import MujocoViserScene

        with self._lock:
            self.server.scene.reset()
            job._scene = MujocoViserScene(self.server, model)

    # -- runs ----------------------------------------------------------------------------------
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
        speed: float = 1.0,
        record: bool = True,
    ) -> RolloutJob:
        from dr_core.viz.player import check_speed

        speed = check_speed(speed)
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
            if mirrored:
                # That reset rendered, so this thread holds the renderer's GL context, and an EGL
                # context is current in one thread only: free it; the rollout thread makes its
                # own. (Closing an RLBench env would shut its simulator down.)
                env.close()
            # The method: a registry name (sa-icl, bs, recompose, ...) or icl/recompose with an
            # ablation, on the Settings tab's backends, built by the factory dr eval uses.
            from dr_core import methods

            choice = f"{predictor}/{ablation or 'sa-icl'}" if predictor in ("icl", "recompose") else predictor
            method = methods.session_method(methods.parse_method(choice), self.ws)
            view = methods.method_view(method, self.ws)
            planner = methods.build_planner(method, view, task=task, seed=seed, variation=variation)
            pred = methods.build_predictor(method, view, planner)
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
            run_id=next(self._ids),
            _env=env,
        )
        job._llms = tuple(
            c for c in (getattr(pred, "llm", None), getattr(planner, "llm", None)) if c is not None
        )
        if mirrored:
            job.recorder = TrajectoryRecorder()
            env.controller.hooks.append(job.recorder)
        if self.server is not None and mirrored:
            self._take_view(job)
            self._new_scene(job, env.sim.model)

        def on_decision(decision: Any) -> None:
            if job.recorder is not None and not len(job.recorder):
                job.recorder.start(env.sim.data)  # the episode reset: its sim time 0
                job.recorder.step = 1
                if job._scene is not None:
                    job._scene.frame(env.sim.data)
            job.decision_poses.append([self.ws.codec.decode(a)[:2] for a in decision.actions])

        def on_step(record: StepRecord, obs: Any) -> None:
            image = obs.cameras["front"].rgb if "front" in obs.cameras else None
            qpos = env.sim.data.qpos.copy() if mirrored else np.zeros(0)
            job.snapshots.append(Snapshot(qpos=qpos, image=image, ee=record.executed_position))
            job.steps.append(record)
            if job.recorder is not None:
                job.recorder.end_step(env.sim.data, record.executed_position)
                job.recorder.step = record.step + 1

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
                if job.recorder is not None:
                    job.recorder.finished = True
                    if job.stop.is_set() and job.playback is not None:
                        job.playback.halt()  # Stop: the view stops where it is
                    if record and job.result is not None and len(job.recorder):
                        try:
                            job.recording = self.save_recording(job)
                        except OSError as e:
                            job.error = f"the run finished but its recording could not be saved: {e}"
                # The renderer's GL context belongs to this thread: release it here. The model
                # and the snapshots stay for replay.
                env.close()
                if job.playback is not None and job.playback.done:
                    self._refresh_overlay(job)  # e.g. stopped: the view tells the outcome now

        if job._scene is not None:
            from dr_core.viz.player import Playback

            job.playback = Playback(job.recorder, lambda i: self._render(job, job.recorder, i), speed)
            if show_demo_paths:
                paths = {d.id: [kf.gripper_pose.position for kf in d.keyframes] for d in self.ws.demos()[:5]}
                job._scene.show_demo_paths(paths)
            if self._overlay is not None:
                self._overlay.content = f"**{job.label.capitalize()}**  \n*{job.instruction}*  \nthinking…"
        job.thread = threading.Thread(target=work, name=f"rollout-{task}-{seed}", daemon=True)
        job.thread.start()
        if job.playback is not None:
            # Playback starts when the tab first polls (watch), so a fast episode is not half
            # played before the page shows it; without a tab it starts after AUTOPLAY_S.
            t = threading.Timer(AUTOPLAY_S, job.watch)
            t.daemon = True
            t.start()
        return job

    def stop(self, job: RolloutJob) -> str:
        """Stop ``job`` now: no further action runs, and an LLM request in flight is cancelled
        where the client can cancel (the worker-process client can)."""
        if not job.running:
            if job.playing:
                job.playback.halt()
                return "playback stopped"
            return "nothing is running"
        job.stop.set()
        cancelled = False
        # The model is shared by every session: cancel only the request this job's thread sent.
        thread = job.thread.ident if job.thread is not None else None
        for client in job._llms:
            cancel = getattr(client, "cancel", None)
            cancelled = (bool(cancel(thread=thread)) if callable(cancel) else False) or cancelled
        if job.playback is not None:
            job.playback.halt()
        self._refresh_overlay(job)
        return "stopping… " + (
            "(the LLM request in flight was cancelled)" if cancelled else "(after the current motion)"
        )

    def replay(self, job: RolloutJob, step: int) -> np.ndarray | None:
        """Show step ``step`` (1-based) of a finished rollout in the 3D view; returns its image."""
        if not job.snapshots:
            return None
        i = int(np.clip(step, 1, len(job.snapshots))) - 1
        snap = job.snapshots[i]
        if job.playback is not None and job.recorder is not None:
            ends = [k for k, s in enumerate(job.recorder.steps) if s == i + 1]
            if ends:
                job.playback.pause()
                job.playback.seek(job.recorder.times[ends[-1]])
        return snap.image

    # -- recordings ----------------------------------------------------------------------------
    def save_recording(self, job: RolloutJob) -> Path:
        r = job.result
        meta = {
            "task": job.task,
            "seed": job.seed,
            "variation": job.variation,
            "instruction": job.instruction,
            "predictor": job.predictor_name,
            "plan_source": job.plan_source,
            "max_steps": job.max_steps,
            "steps": len(job.steps),
            "outcome": r.outcome if r else "",
            "reason": r.reason if r else job.error,
            "verdict": job.outcome().split(" ", 1)[0] if r else "FAILED",
            "decision_poses": [[[list(p), list(q)] for p, q in d] for d in job.decision_poses],
            "step_decisions": [s.decision for s in job.steps],
        }
        stamp = time.strftime("%Y%m%d-%H%M%S")
        name = f"{stamp}-{job.task}-seed{job.seed}-run{job.run_id}.npz"
        return job.recorder.snapshot(meta).save(self.recordings_dir / name)

    def recordings(self) -> list[str]:
        """Saved recordings, newest first (file names under the recordings folder)."""
        if not self.recordings_dir.is_dir():
            return []
        return sorted((p.name for p in self.recordings_dir.glob("*.npz")), reverse=True)

    def play_recording(self, name: str, speed: float = 1.0) -> RolloutJob:
        """Replay a saved recording in the 3D view (no episode runs)."""
        from dr_core.rollout import TrajectoryError
        from dr_core.viz.player import Playback, check_speed

        speed = check_speed(speed)
        if self.server is None:
            raise DRError("replaying a recording needs the 3D view (start the app with a viser port)")
        names = self.recordings()
        if not re.fullmatch(r"[\w.\-]+\.npz", name or "") or name not in names:
            raise TrajectoryError(
                f"no recording {name!r} in {self.recordings_dir}; "
                f"recordings: {', '.join(names[:10]) or 'none yet'}"
            )
        traj = RecordedTrajectory.load(self.recordings_dir / name)
        m = traj.meta
        env = self.ws.make_env(m["task"], render=False)  # only its model: the geoms to draw
        try:
            if traj.body_pos.shape[1] != env.sim.model.nbody:
                raise TrajectoryError(
                    f"{name} has {traj.body_pos.shape[1]} bodies but task {m['task']} has "
                    f"{env.sim.model.nbody}: it was recorded with another version of the scene"
                )
            job = RolloutJob(
                task=m["task"],
                seed=int(m.get("seed") or 0),
                predictor_name=str(m.get("predictor", "")),
                max_steps=int(m.get("max_steps") or m.get("steps") or 0),
                variation=m.get("variation"),
                instruction=str(m.get("instruction", "")),
                plan_source=str(m.get("plan_source", "")),
                run_id=next(self._ids),
                replay_of=name,
                replay_meta=dict(m),
            )
            job.decision_poses = [[(tuple(p), tuple(q)) for p, q in d] for d in m.get("decision_poses", [])]
            job.recorder = _frames_of(traj)
            self._take_view(job)
            self._new_scene(job, env.sim.model)
        finally:
            env.close()
        lo = traj.body_pos[0, 1:].min(axis=0) - 0.12
        hi = traj.body_pos[0, 1:].max(axis=0) + 0.12
        lo[2] = max(0.0, lo[2] - 0.12)
        from dr_core.viz.scene import frame_camera

        frame_camera(self.server, lo, hi, clients=True)
        job.playback = Playback(job.recorder, lambda i: self._render(job, job.recorder, i), speed).start()
        return job

    def _refresh_overlay(self, job: RolloutJob) -> None:
        if self._overlay is not None and job is self._live:
            self._overlay.content = job.overlay()

    def set_speed(self, job: RolloutJob | None, speed: float) -> None:
        if job is not None and job.playback is not None:
            job.playback.set_speed(speed)
            self._refresh_overlay(job)

    def toggle_pause(self, job: RolloutJob | None) -> str:
        if job is None or job.playback is None:
            return "nothing to play"
        if job is not self._live:
            shown = self._live.label if self._live is not None else "nothing"
            raise DRError(f"the 3D view now shows {shown}; replay this run's recording to watch it again")
        if job.playback.paused or job.playback.done:
            job.playback.play()
            state = "playing"
        else:
            job.playback.pause()
            state = "paused"
        self._refresh_overlay(job)
        return state

    def seek(self, job: RolloutJob | None, t: float) -> None:
        if job is not None and job.playback is not None and job is self._live:
            job.playback.seek(float(t))


class _frames_of:  # noqa: N801 - reads like the function it stands for
    """A loaded recording through the recorder's read interface (what Playback and _render use)."""

    def __init__(self, traj: RecordedTrajectory):
        self.times = traj.times.tolist()
        self.steps = traj.step.tolist()
        self.body_pos, self.body_quat = traj.body_pos, traj.body_quat
        self.ee = [tuple(p) for p in traj.ee]
        self.finished = True

    @property
    def duration_s(self) -> float:
        return self.times[-1] if self.times else 0.0

    def __len__(self) -> int:
        return len(self.times)
