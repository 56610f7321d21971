"""Live rollouts for the dashboard: a background episode, played in real time in a viser view.

:class:`RolloutJob` runs :func:`dr_core.rollout.run_episode` in a thread. On the MuJoCo suite a
:class:`~dr_core.rollout.TrajectoryRecorder` samples the executed motion in sim time, and a
:class:`~dr_core.viz.player.Playback` shows it at 1x real time (0.25x-4x, pause, seek), so an
episode computed in two seconds is still watched at its true speed; the outcome is told when the
playback reaches it. A finished or stopped run is saved as a recording
(``<library>/recordings/*.npz``) that any session can replay later in the same view.

The scene is drawn at the episode's start pose before the first decision, so the view shows the
arm from its first frame. The tab's status line and the view's overlay are both written from
one :class:`RolloutStatus` reading of the job, so they tell the same step, stage and outcome; the
episode reports its stage (deciding, executing step k) as it goes, and, when the sim is slower
than real time, by how much. Stop ends the step in progress at the next control tick and
cancels the LLM request of the episode's thread, including one it starts after Stop.

One viser server serves every browser session: the view says which run it shows, and each tab
says when that run is another session's.
"""

from __future__ import annotations

import itertools
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from dr_core.exceptions import DRError
from dr_core.rollout import (
    EpisodeResult,
    EpisodeStopped,
    RecordedTrajectory,
    StepRecord,
    TrajectoryRecorder,
    run_episode,
)
from dr_core.workbench.rollout_status import RolloutStatus

STEP_COLUMNS = ["step", "skill", "action", "executed position", "gripper", "status"]
RECORDINGS_DIR = "recordings"  # under the library folder (always a data root)
AUTOPLAY_S = 3.0  # a live run nobody polls starts playing after this long
MIN_STEPPING_S = 0.5  # wall seconds of stepping before the real-time factor is told
CANCEL_EVERY_S = 0.2  # after Stop, how often a new LLM request of the episode thread is cancelled

Report = Callable[[str], None]  # told each stage of starting a run, e.g. "building the predictor"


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
    stage: str = "starting"  # the episode thread's: "starting", dr_core.rollout.STAGES, "finished"
    stage_step: int = 0
    _stage_since: float = field(default_factory=time.perf_counter)
    _stepping_s: float = 0.0  # wall seconds the env spent in the steps before the current one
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

    def enter_stage(self, stage: str, step: int) -> None:
        """The episode thread moved on (run_episode's ``on_stage``, then "finished")."""
        now = time.perf_counter()
        if self.stage == "stepping":
            self._stepping_s += now - self._stage_since
        self.stage, self.stage_step, self._stage_since = stage, int(step), now

    def realtime(self) -> float | None:
        """Sim seconds per wall second while the env stepped (decisions excluded); None until
        enough stepping was timed, for a replay, and without a recorder (RLBench)."""
        if self.recorder is None or self.replay_of:
            return None
        wall = self._stepping_s
        if self.stage == "stepping":
            wall += time.perf_counter() - self._stage_since
        if wall < MIN_STEPPING_S:
            return None
        return self.recorder.duration_s / wall

    def decoding(self) -> str:
        """How far the episode's LLM request has decoded, while it decides ("" otherwise)."""
        if self.stage != "deciding" or self.thread is None:
            return ""
        from dr_core.llm.base import decoding_text

        return decoding_text(self._llms, self.thread.ident)

    def status(self) -> RolloutStatus:
        """The run now: what the tab's status line and the view's overlay both say."""
        pb = self.playback
        ended = self.result is not None or bool(self.replay_of)
        recorded = self.recorder is not None and bool(self.recorder.finished)
        return RolloutStatus(
            title=f"Replay of {self.replay_of}" if self.replay_of else self.label.capitalize(),
            instruction=self.instruction,
            step=self.shown_step(),
            max_steps=self.max_steps,
            stage=self.stage,
            stage_step=self.stage_step,
            decoding=self.decoding(),
            predictor=self.predictor_name,
            replay=bool(self.replay_of),
            playing=pb is not None and not pb.done,
            paused=pb is not None and pb.paused,
            speed=pb.speed if pb is not None else None,
            position_s=pb.position if pb is not None else self.sim_time_s(),
            duration_s=(pb.duration_s if pb is not None else self.sim_time_s()) if recorded else None,
            realtime=self.realtime(),
            stopping=self.stop.is_set() and self.running,
            outcome=self.outcome() if ended and (pb is None or pb.done) else "",
            played_wall_s=pb.played_wall_s if pb is not None else None,
            recording=self.recording.name if self.recording is not None else "",
            error=self.error,
            elapsed_s=time.time() - self.started,
        )

    def progress(self) -> str:
        """The tab's status line (the same reading as :meth:`overlay`)."""
        return self.status().text()

    def overlay(self) -> str:
        """What the 3D view prints over the scene (the same reading as :meth:`progress`)."""
        return self.status().overlay()

    def step_rows(self, upto: int | None = None) -> list[list[Any]]:
        """The steps the viewer has seen (or the first ``upto``, e.g. a status's step)."""
        n = self.shown_step() if upto is None else upto
        return [
            [
                s.step,
                s.skill,
                str(list(s.action)),
                "({:.3f}, {:.3f}, {:.3f})".format(*s.executed_position),
                "open" if s.gripper_open else "closed",
                s.status,
            ]
            for s in self.steps[:n]
        ]

    def images(self, upto: int | None = None) -> list[np.ndarray]:
        n = self.shown_step() if upto is None else upto
        return [s.image for s in self.snapshots[:n] if s.image is not None]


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
        self._overlay_text = ""
        if self.server is not None:
            from dr_core.viz.scene import WORKSPACE_HI, WORKSPACE_LO, frame_camera

            frame_camera(self.server, WORKSPACE_LO, WORKSPACE_HI)  # before any browser connects
            self._overlay_text = "**No run yet** — press Run in the Rollout tab"
            self._overlay = self.server.gui.add_markdown(self._overlay_text)

    # -- the shared view -----------------------------------------------------------------------
    @property
    def live(self) -> RolloutJob | None:
        return self._live

    def live_scene(self) -> Any:
        return self._live._scene if self._live is not None else None

    @property
    def overlay_text(self) -> str:
        """What the 3D view's overlay shows now (the markdown every browser is sent)."""
        return self._overlay_text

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

    def _set_overlay(self, text: str) -> None:
        """Send ``text`` to the view's overlay when it changed (the caller holds the lock)."""
        if self._overlay is not None and text != self._overlay_text:
            self._overlay_text = text
            self._overlay.content = text

    def _refresh_overlay(self, job: RolloutJob) -> None:
        self.publish(job)

    def publish(self, job: RolloutJob) -> RolloutStatus:
        """Read ``job`` once, show that reading in the 3D view's overlay (if the view is the
        job's) and return it: the tab writes its status line from the same reading."""
        with self._lock:
            status = job.status()
            if job is self._live:
                self._set_overlay(status.overlay())
        return status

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
            self._set_overlay(job.overlay())

    def _new_scene(self, job: RolloutJob, model: Any, pose: Any) -> None:
        """Draw ``model`` for ``job``, every body at ``pose`` (``xpos``/``xquat``, e.g. the
        episode's reset MjData), and frame the view on it."""
        from dr_core.viz import MujocoViserScene

        with self._lock:
            self.server.scene.reset()
            job._scene = MujocoViserScene(self.server, model, pose=pose)
        job._scene.frame(pose)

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
        report: Report | None = None,
    ) -> RolloutJob:
        """Start an episode in a background thread and return its job at once; ``report`` is
        told each stage of the start (building the scene, the predictor, the 3D view)."""
        from dr_core.viz.player import check_speed

        say = report or (lambda _text: None)
        speed = check_speed(speed)
        if self.server is not None and self._live is not None and self._live.running:
            # One 3D view serves every browser session: two live rollouts would draw over each other.
            raise DRError(
                f"the 3D view is showing another rollout ({self._live.task}, seed {self._live.seed}); "
                "wait for it to finish or stop it"
            )
        say(f"building the {env_backend} scene of {task}")
        if env_backend == "mujoco":
            env = self.ws.make_env(task, cameras=("front",), image_size=(192, 192))
        else:
            env = self.ws.make_env(task, env_backend)
        mirrored = hasattr(env, "sim")  # only a MuJoCo scene can be mirrored into the 3D view
        try:
            # The episode starts here, so its instruction and variation are known before it
            # runs (the oracle plan follows the variation, and the tab shows the instruction);
            # the rollout thread continues from this reset.
            say(f"resetting the scene (seed {seed})")
            descriptions, first_obs = env.reset(seed=seed, variation=variation)
            variation = int(env.get_state().get("variation") or 0)
            if mirrored:
                # That reset rendered, so this thread holds the renderer's GL context, and an EGL
                # context is current in one thread only: free it; the rollout thread makes its
                # own. (Closing an RLBench env would shut its simulator down.)
                env.close()
            # The method: a registry name (sa-icl, bs, recompose, ...) or icl/recompose with an
            # ablation, on the Settings tab's backends, built by the factory dr eval uses.
            from dr_core import methods
            from dr_core.run_config import PREDICTORS, PredictorConfig

            say(f"building the predictor {predictor}")
            if predictor in PREDICTORS:
                chosen = PredictorConfig(kind=predictor, ablation=ablation or "sa-icl")
            else:
                chosen = methods.parse_method(predictor)
            run = methods.choose(chosen, self.ws.run)
            planner, pred = methods.build(
                run, self.ws.derive(run), task=task, episode_seed=seed, variation=variation
            )
        except DRError:
            env.close()
            raise
        from dr_core.recompose.predictors import plan_source_label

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

            def stop_hook(*_: Any) -> None:
                # Every control tick of a step: Stop ends the motion now, not at the step's end.
                if job.stop.is_set() and job.stage == "stepping":
                    raise EpisodeStopped(f"stopped by the user during step {job.stage_step}")

            env.controller.hooks.extend([job.recorder, stop_hook])
        if self.server is not None and mirrored:
            say("drawing the scene in the 3D view")
            self._take_view(job)
            # Posed as the episode starts: the view shows the whole arm before the first
            # decision, not bodies at the origin.
            self._new_scene(job, env.sim.model, env.sim.data)

        def on_stage(stage: str, step: int) -> None:
            if stage == "reset" and job.recorder is not None:
                job.recorder.start(env.sim.data)  # the start pose at sim time 0, before step 1
                job.recorder.step = 1
            job.enter_stage(stage, step)
            self._refresh_overlay(job)

        def on_decision(decision: Any) -> None:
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
                    started=(descriptions, first_obs),  # the reset above: the episode starts there
                    max_steps=limit,
                    stop=job.stop,
                    on_step=on_step,
                    on_decision=on_decision,
                    on_stage=on_stage,
                )
            except DRError as e:
                job.error = str(e)
            except Exception as e:  # noqa: BLE001 - a background thread must report, not die silently
                job.error = f"{type(e).__name__}: {e}"
            finally:
                job.enter_stage("finished", len(job.steps))
                if job.recorder is not None:
                    job.recorder.finished = True
                    if job.stop.is_set() and job.playback is not None:
                        job.playback.halt()  # Stop: the view stops where it is
                    # A stopped run is kept too: its recording says STOPPED and has the steps it ran.
                    if record and job.result is not None and len(job.recorder):
                        try:
                            job.recording = self.save_recording(job)
                        except OSError as e:
                            job.error = f"the run finished but its recording could not be saved: {e}"
                # The renderer's GL context belongs to this thread: release it here. The model
                # and the snapshots stay for replay.
                env.close()
                self._refresh_overlay(job)  # e.g. stopped: the view tells the outcome now

        if job._scene is not None:
            from dr_core.viz.player import Playback

            job.playback = Playback(job.recorder, lambda i: self._render(job, job.recorder, i), speed)
            if show_demo_paths:
                paths = {d.id: [kf.gripper_pose.position for kf in d.keyframes] for d in self.ws.demos()[:5]}
                job._scene.show_demo_paths(paths)
            self._refresh_overlay(job)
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
        """Stop ``job`` now: the step in progress ends at its next control tick (MuJoCo), no
        further action runs, and the LLM request of the job's thread is cancelled, both the one
        in flight and any it starts later (one that waited for the shared model, or that follows
        a retrieval), where the client can cancel (the worker-process client can)."""
        if not job.running:
            if job.playing:
                job.playback.halt()
                return "playback stopped"
            return "nothing is running"
        job.stop.set()
        cancelled = self._cancel_llm(job)
        if job.playback is not None:
            job.playback.halt()
        self._refresh_overlay(job)
        threading.Thread(target=self._keep_cancelling, args=(job,), name="rollout-stop", daemon=True).start()
        if cancelled:
            return "stopping… (the LLM request in flight was cancelled)"
        return "stopping… " + (
            "(the motion in progress ends now)" if job.recorder is not None else "(after the current step)"
        )

    @staticmethod
    def _cancel_llm(job: RolloutJob) -> bool:
        # The model is shared by every session: cancel only the request this job's thread sent.
        thread = job.thread.ident if job.thread is not None else None
        cancelled = False
        for client in job._llms:
            cancel = getattr(client, "cancel", None)
            cancelled = (bool(cancel(thread=thread)) if callable(cancel) else False) or cancelled
        return cancelled

    def _keep_cancelling(self, job: RolloutJob) -> None:
        """After Stop, cancel every LLM request the job's thread starts until it ends."""
        while job.thread is not None and job.thread.is_alive():
            self._cancel_llm(job)
            job.thread.join(timeout=CANCEL_EVERY_S)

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
                stage="finished",
            )
            job.decision_poses = [[(tuple(p), tuple(q)) for p, q in d] for d in m.get("decision_poses", [])]
            job.recorder = _frames_of(traj)
            self._take_view(job)
            self._new_scene(
                job, env.sim.model, SimpleNamespace(xpos=traj.body_pos[0], xquat=traj.body_quat[0])
            )
        finally:
            env.close()
        job.playback = Playback(job.recorder, lambda i: self._render(job, job.recorder, i), speed).start()
        return job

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
