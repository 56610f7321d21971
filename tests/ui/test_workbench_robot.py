"""The real-robot panel's logic against a fake XArmAPI, and the dashboard's RLBench import."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from dr_core.actions import ActionCodec
from dr_core.exceptions import DRError
from dr_core.workbench import importing
from dr_core.workbench import robot as wb

# The fake XArmAPI of the robot tests, loaded by path (a conftest is not importable by name).
_spec = importlib.util.spec_from_file_location(
    "robots_fake_xarm", Path(__file__).resolve().parents[1] / "robots" / "conftest.py"
)
_fake = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_fake)
FakeXArmAPI, WRITE_CALLS = _fake.FakeXArmAPI, _fake.WRITE_CALLS

CODEC = ActionCodec((0.0, -0.5, 0.0), (1.0, 0.5, 1.0))
ACTIONS = json.dumps([[40, 50, 20, 0, 36, 36, 1], [99, 99, 99, 0, 36, 36, 0]])  # the second is off the table


def test_dry_run_logs_and_sends_no_motion():
    api = FakeXArmAPI()
    s = wb.RobotSession()
    wb.connect(s, "10.0.0.1", dry_run=True, auth_enabled=False, api=api)
    rows, poses = wb.preview(s, CODEC, ACTIONS)
    assert len(rows) == 2 and rows[1][2].startswith("target (") and "clipped" in rows[1][2]
    with pytest.raises(DRError, match="tick"):
        wb.arm(s, confirmed=False)
    wb.arm(s, confirmed=True)
    wb.execute(s)
    s.thread.join(timeout=30)
    assert s.result.startswith("done: 2 of 2")
    motion = [c for c, _ in api.calls if c in WRITE_CALLS and c != "emergency_stop"]
    assert motion == []  # a dry run sends nothing that moves
    log = wb.log_rows(s)
    assert any(r[1] == "set_position" and r[2].startswith("logged only") for r in log)


def test_real_motion_needs_a_login_and_a_preview():
    s = wb.RobotSession()
    with pytest.raises(DRError, match="needs a login"):
        wb.connect(s, "10.0.0.1", dry_run=False, auth_enabled=False, api=FakeXArmAPI())
    wb.connect(s, "10.0.0.1", dry_run=False, auth_enabled=True, api=FakeXArmAPI())
    with pytest.raises(DRError, match="preview the actions first"):
        wb.arm(s, confirmed=True)
    with pytest.raises(DRError, match="JSON list of 7-int lists"):
        wb.preview(s, CODEC, "[[1, 2]]")


def test_stop_interrupts_a_real_motion():
    api = FakeXArmAPI(move_time=5.0)
    s = wb.RobotSession()
    wb.connect(s, "10.0.0.1", dry_run=False, auth_enabled=True, api=api)
    wb.preview(s, CODEC, ACTIONS)
    wb.arm(s, confirmed=True)
    wb.execute(s)
    import time

    time.sleep(0.3)
    assert "stopped" in wb.stop(s)
    s.thread.join(timeout=10)
    assert s.result.startswith("stopped after") and api.interrupted >= 1
    sent = [p for c, p in api.calls if c == "set_position"]
    lo, hi = [v * 1000 for v in (0.20, -0.30, 0.02)], [v * 1000 for v in (0.60, 0.30, 0.40)]
    assert all(lo[i] - 1e-6 <= p[k] <= hi[i] + 1e-6 for p in sent for i, k in enumerate("xyz"))


def test_dashboard_import_of_an_rlbench_folder(tmp_path):
    from tests.rlbench_fixture import write_dataset

    write_dataset(tmp_path / "rlbench", episodes=2)
    summary, report = importing.import_rlbench_folder(str(tmp_path / "rlbench"), str(tmp_path / "lib"))
    assert "python3 app.py --library" in summary and (tmp_path / "lib" / "library.db").exists()
    with pytest.raises(DRError, match="RLBench folder not found"):
        importing.import_rlbench_folder(str(tmp_path / "nope"), str(tmp_path / "lib2"))


def test_the_status_line_is_the_current_state_and_the_events_are_bounded():
    s = wb.RobotSession()
    wb.connect(s, "10.0.0.1", dry_run=True, auth_enabled=False, api=FakeXArmAPI())
    wb.preview(s, CODEC, ACTIONS)
    wb.arm(s, confirmed=True)
    for _ in range(6):  # runs and stops pile up events...
        wb.execute(s)
        s.thread.join(timeout=30)
        wb.stop(s)
        wb.arm(s, confirmed=True)
    wb.stop(s)
    line = wb.status_text(s)
    assert line.count("stopped") == 1 and "done:" not in line and "armed (dry run)" not in line, line
    events = wb.event_log(s).splitlines()
    assert len(events) == wb.EVENT_LOG_SIZE and "stopped: stop button" in events[0]  # newest first
    wb.connect(s, "", dry_run=True, auth_enabled=False, api=FakeXArmAPI())  # a new connection
    assert "stopped" not in wb.status_text(s) and "connected to no robot" in wb.event_log(s).splitlines()[0]
