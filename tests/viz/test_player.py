"""The playback clock (real time at 1x, speeds, pause, seek, waiting on a live recording) and the
recording file (round trip, refusal of other files), on the real MuJoCo scene model."""

from __future__ import annotations

import time

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from dr_core.rollout import RecordedTrajectory, TrajectoryError, TrajectoryRecorder  # noqa: E402
from dr_core.viz.player import Playback, PlaybackError  # noqa: E402

XML = """
<mujoco>
  <option timestep="0.01"/>
  <worldbody>
    <body name="arm" pos="0 0 0.5">
      <joint name="hinge" type="hinge" axis="0 0 1"/>
      <geom type="capsule" size="0.02 0.1"/>
    </body>
  </worldbody>
</mujoco>
"""


def record(seconds: float, steps: int = 2) -> TrajectoryRecorder:
    """A recorder fed by real mj_step ticks: ``steps`` env steps over ``seconds`` of sim time."""
    model = mujoco.MjModel.from_xml_string(XML)
    data = mujoco.MjData(model)
    sim = type("Sim", (), {"model": model, "data": data})()
    rec = TrajectoryRecorder(fps=30)
    rec.start(data)
    for k in range(1, steps + 1):
        rec.step = k
        for _ in range(int(round(seconds / steps / model.opt.timestep))):
            data.qvel[0] = 1.0
            mujoco.mj_step(model, data)
            rec(sim, "move", True)
        rec.end_step(data, (float(k), 0.0, 0.0))
    rec.finished = True
    return rec


def test_the_recorder_samples_in_sim_time():
    rec = record(0.6)
    assert rec.duration_s == pytest.approx(0.6, abs=1e-6)
    # At most 30 frames per sim second (here every 4th 10 ms tick), plus the start pose.
    assert 15 <= len(rec) <= 21 and np.median(np.diff(rec.times)) >= 1 / 30
    assert rec.steps[0] == 0 and rec.steps[-1] == 2 and list(rec.ee) == [(1.0, 0, 0), (2.0, 0, 0)]


def test_playback_at_1x_lasts_the_sim_time_and_4x_a_quarter():
    shown = []
    pb = Playback(record(0.6), shown.append, speed=1.0).start()
    pb._thread.join(timeout=10)
    assert pb.done and pb.played_wall_s >= 0.6 and shown[-1] == len(pb.frames) - 1
    fast = Playback(record(0.6), lambda i: None, speed=4.0).start()
    fast._thread.join(timeout=10)
    assert 0.15 <= fast.played_wall_s < 0.6


def test_pause_holds_and_seek_shows_the_frame():
    shown = []
    pb = Playback(record(0.6), shown.append, speed=0.25).start()
    time.sleep(0.2)
    pb.pause()
    held = pb.position
    time.sleep(0.2)
    assert pb.position == held and not pb.done
    pb.seek(0.5)
    assert shown[-1] == pb.frame_index() and pb.frames.times[shown[-1]] <= 0.5 + 1e-9
    assert pb.step() == 2
    pb.set_speed(4.0)
    pb.play()
    pb._thread.join(timeout=10)
    assert pb.done
    with pytest.raises(PlaybackError, match=r"0.25..4.0"):
        pb.set_speed(8)


def test_playback_waits_for_a_live_recording():
    rec = record(0.3)
    rec.finished = False  # the episode still runs
    pb = Playback(rec, lambda i: None, speed=4.0).start()
    time.sleep(0.3)
    assert not pb.done and pb.position == pytest.approx(rec.duration_s)
    rec.finished = True
    pb._thread.join(timeout=5)
    assert pb.done


def test_a_recording_round_trips_and_other_files_are_refused(tmp_path):
    traj = record(0.4).snapshot({"task": "t", "seed": 3})
    path = traj.save(tmp_path / "r.npz")
    back = RecordedTrajectory.load(path)
    assert back.meta == {"task": "t", "seed": 3} and len(back) == len(traj)
    assert np.allclose(back.qpos, traj.qpos) and np.allclose(back.body_quat, traj.body_quat, atol=1e-6)
    assert back.frame_at(10.0) == len(back) - 1 and back.frame_at(0.0) == 0
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(TrajectoryError, match="not a rollout recording"):
        RecordedTrajectory.load(tmp_path / "other.npz")
    with pytest.raises(TrajectoryError, match="no recording"):
        RecordedTrajectory.load(tmp_path / "missing.npz")
