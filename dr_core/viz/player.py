"""A playback clock over recorded frames: real time at 1x, speed 0.25x-4x, pause and seek.

The episode thread records frames in sim time (:class:`~dr_core.rollout.TrajectoryRecorder`);
the player advances its position with the wall clock times the speed and hands the frame at
that position to ``render`` (which poses the 3D view). While the episode is still running and
the position reaches the newest frame, the player waits there, so playback never runs ahead of
the simulation and at 1x it lasts at least the episode's sim time.
"""

from __future__ import annotations

import bisect
import threading
import time
from collections.abc import Callable
from typing import Any

from dr_core.exceptions import DRError

SPEEDS = (0.25, 0.5, 1.0, 2.0, 4.0)
MIN_SPEED, MAX_SPEED = SPEEDS[0], SPEEDS[-1]


class PlaybackError(DRError):
    """A playback setting out of range."""


def check_speed(speed: float) -> float:
    try:
        s = float(speed)
    except (TypeError, ValueError):
        raise PlaybackError(f"speed must be a number in {MIN_SPEED}..{MAX_SPEED}, got {speed!r}") from None
    if not MIN_SPEED <= s <= MAX_SPEED:
        raise PlaybackError(f"speed must be in {MIN_SPEED}..{MAX_SPEED} (x real time), got {s}")
    return s


class Playback:
    """Plays ``frames`` (a :class:`TrajectoryRecorder`, possibly still recording) through ``render``.

    Args:
        frames: has ``times`` (growing list of sim seconds), ``steps`` and ``finished``.
        render: called with a frame index whenever the shown frame changes (from the player's
            thread, or the caller's on :meth:`seek`).
        speed: x real time.
        fps: how often the clock ticks.
    """

    def __init__(self, frames: Any, render: Callable[[int], None], speed: float = 1.0, fps: float = 30.0):
        self.frames = frames
        self.render = render
        self.speed = check_speed(speed)
        self.period = 1.0 / fps
        self.position = 0.0  # sim seconds
        self.paused = False
        self.halted = False  # ended early (the user stopped the run)
        self.started_wall: float | None = None
        self.ended_wall: float | None = None  # when playback reached the end
        self._shown = -1
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._quit = threading.Event()

    # -- state --------------------------------------------------------------------------------
    @property
    def duration_s(self) -> float:
        t = self.frames.times
        return t[-1] if len(t) else 0.0

    @property
    def done(self) -> bool:
        """Everything recorded has been shown and nothing more will be recorded."""
        return self.halted or (bool(self.frames.finished) and self.position >= self.duration_s - 1e-9)

    @property
    def played_wall_s(self) -> float | None:
        """Wall seconds from the start of playback to its end (None while it plays)."""
        if self.started_wall is None or self.ended_wall is None:
            return None
        return self.ended_wall - self.started_wall

    def frame_index(self) -> int:
        t = self.frames.times
        if not len(t):
            return -1
        return max(0, bisect.bisect_right(t, self.position + 1e-9) - 1)

    def step(self) -> int:
        """The env step of the frame shown (0: before the first step)."""
        i = self.frame_index()
        return int(self.frames.steps[i]) if i >= 0 else 0

    # -- control ------------------------------------------------------------------------------
    def start(self) -> Playback:
        if self.started_wall is None:
            self.started_wall = time.perf_counter()
        if self._thread is None or not self._thread.is_alive():
            self._quit.clear()
            self._thread = threading.Thread(target=self._run, name="playback", daemon=True)
            self._thread.start()
        return self

    def set_speed(self, speed: float) -> None:
        self.speed = check_speed(speed)

    def pause(self) -> None:
        self.paused = True

    def play(self) -> None:
        if self.halted and self.frames.finished:  # a stopped run, fully recorded: watch it again
            self.halted = False
            self.ended_wall = None
        if self.done and not self.halted:  # at the end: play again from the start
            self.seek(0.0)
        self.paused = False
        self.start()

    def halt(self) -> None:
        """End playback where it is (the run was stopped); seeking still works."""
        self.halted = True
        if self.started_wall is None:  # stopped before it began: it played for no time
            self.started_wall = time.perf_counter()
        self._finish()

    def seek(self, t: float) -> None:
        with self._lock:
            self.position = float(min(max(0.0, t), self.duration_s))
            if not self.done:
                self.ended_wall = None
        self._show(force=True)
        if not self.paused and not self.done:
            self.start()

    def close(self) -> None:
        self._quit.set()

    # -- the clock ----------------------------------------------------------------------------
    def _show(self, force: bool = False) -> None:
        i = self.frame_index()
        if i >= 0 and (force or i != self._shown):
            self._shown = i
            self.render(i)

    def _finish(self) -> None:
        if self.ended_wall is None:
            self.ended_wall = time.perf_counter()

    def _run(self) -> None:
        last = time.perf_counter()
        while not self._quit.is_set():
            now = time.perf_counter()
            with self._lock:
                if not self.paused and not self.halted:
                    # Never past the newest frame: while the episode still runs, wait there.
                    self.position = min(self.position + (now - last) * self.speed, self.duration_s)
            last = now
            self._show()
            if self.done:
                self._finish()
                return
            time.sleep(self.period)
