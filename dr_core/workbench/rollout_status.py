"""What a live rollout is doing, read once and written twice: the Rollout tab's status line and
the 3D view's overlay come from the same :class:`RolloutStatus`, so they agree on the step the
view shows, the episode's stage and its outcome, and both say when the sim runs slower than
real time (sim seconds per wall second while the env steps)."""

from __future__ import annotations

from dataclasses import dataclass

SLOW_SIM = 0.95  # a sim slower than this (x real time) is said to be slow


@dataclass(frozen=True, kw_only=True)
class RolloutStatus:
    """One reading of a run. The tab's status line (:meth:`text`) and the 3D view's overlay
    (:meth:`overlay`) are both written from it, so they agree on the step, stage and outcome."""

    title: str  # "Run #3 (task, seed 0)" or "Replay of <file>"
    instruction: str
    step: int  # the step the 3D view shows (without a view: the steps computed)
    max_steps: int
    stage: str  # the episode thread's: "starting", dr_core.rollout.STAGES, "finished"
    stage_step: int  # the step that stage is about
    decoding: str = ""  # while deciding: the LLM's count, e.g. "decoded 37 of at most 389 tokens"
    predictor: str
    replay: bool
    playing: bool  # the 3D view is still playing the run
    paused: bool
    speed: float | None  # the playback's (None without a view)
    position_s: float  # where the playback is, in sim seconds
    duration_s: float | None  # the run's sim time, once it is fully recorded
    realtime: float | None  # sim seconds per wall second while the env stepped (None: not known)
    stopping: bool
    outcome: str  # "" until the view reached it (without a view: until the episode ended)
    played_wall_s: float | None
    recording: str  # the file the run was saved to
    error: str
    elapsed_s: float

    @property
    def where(self) -> str:
        return f"step {self.step}/{self.max_steps}"

    def stage_text(self) -> str:
        """What the episode thread is doing now ("" once it ended, and for a replay)."""
        if self.replay or self.stage == "finished":
            return ""
        if self.stage == "deciding":
            text = f"sim: deciding step {self.stage_step} ({self.predictor})"
            return f"{text}, {self.decoding}" if self.decoding else text
        if self.stage == "stepping":
            return f"sim: executing step {self.stage_step}"
        return "sim: reset" if self.stage == "reset" else "sim: starting"

    def realtime_text(self) -> str:
        """'sim running at 0.3× real time' when the sim is slower than real time, else ""."""
        if self.realtime is None or self.realtime >= SLOW_SIM:
            return ""
        verb = "ran" if self.stage == "finished" else "running"
        return f"sim {verb} at {self.realtime:.2g}× real time"

    def text(self) -> str:
        """The tab's status line."""
        if self.error:
            return f"error: {self.error}"
        if self.stopping:
            return (
                f"stopping… (the LLM request in flight is cancelled; no further action runs) · {self.where}"
            )
        if self.playing:
            state = "paused" if self.paused else "playing"
            total = "" if self.duration_s is None else f" of {self.duration_s:.1f}"
            parts = [
                f"{'replay' if self.replay else 'running'}: {self.where}",
                f"{state} {self.speed:g}×",
                f"{self.position_s:.1f}{total} s sim time",
                self.stage_text(),
                self.realtime_text(),
            ]
        elif self.outcome:
            played = self.played_wall_s is not None and bool(self.duration_s)
            parts = [
                ("REPLAY " if self.replay else "") + self.outcome,
                f"sim time {self.duration_s:.1f} s, played in {self.played_wall_s:.1f} s" if played else "",
                self.realtime_text(),
                f"recorded to {self.recording}" if self.recording and not self.replay else "",
            ]
        else:
            parts = [
                f"running: {self.where}",
                self.stage_text(),
                self.realtime_text(),
                f"{self.elapsed_s:.0f} s",
            ]
        return " · ".join(p for p in parts if p)

    def overlay(self) -> str:
        """What the 3D view prints over the scene (markdown)."""
        where = self.where
        if self.speed is not None:
            where += f" · {self.position_s:.1f} s · {self.speed:g}×"
        if self.paused and self.playing:
            where += " · paused"
        sim = " · ".join(p for p in (self.stage_text(), self.realtime_text()) if p)
        if self.error:
            last = f"**error: {self.error}**"
        elif self.outcome:
            last = f"**{self.outcome}**"
        else:
            last = "**stopping…**" if self.stopping else ""
        lines = [f"**{self.title}**", f"*{self.instruction}*", where, sim, last]
        return "  \n".join(x for x in lines if x)
