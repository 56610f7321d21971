"""The real-robot panel's logic: connect, preview, confirm, execute in the background, stop.

Safety lives in :mod:`dr_core.robots` (workspace clipping, speed caps, dry run, arming, stop);
this module only sequences it for a dashboard and refuses real motion unless the dashboard
requires a login.
"""

from __future__ import annotations

import json
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from dr_core.action_text import ActionGrammar
from dr_core.exceptions import ActionError, DRError

if TYPE_CHECKING:
    from dr_core.actions import ActionCodec

LOG_COLUMNS = ["time", "command", "sent", "parameters", "note"]
PREVIEW_COLUMNS = ["#", "target (m)", "clipped", "rpy (deg)", "gripper", "speed (m/s)"]


MAX_ACTIONS_TEXT = 100_000  # characters; a plan is a few hundred
EVENT_LOG_SIZE = 8  # the panel's recent events; every command stays in the command log
_EXAMPLE = "e.g. [[50, 40, 30, 0, 36, 36, 1]]"


def _no_constant(name: str) -> Any:
    # json.loads accepts NaN, Infinity and -Infinity by default; an action bin never is one.
    raise ActionError(f"actions must be integers, got {name}; {_EXAMPLE}")


def parse_actions_text(text: str, codec: ActionCodec) -> list[tuple[int, ...]]:
    """``[[ix, iy, iz, ir, ip, iy, g], ...]`` typed or pasted by the user, every value within
    ``codec``'s range (the workspace's codec); anything else (NaN, Infinity, null, floats,
    booleans, nesting, a bin off the grid) raises :class:`ActionError`."""
    if not isinstance(text, str) or len(text) > MAX_ACTIONS_TEXT:
        raise ActionError(f"actions must be JSON text of at most {MAX_ACTIONS_TEXT} characters, {_EXAMPLE}")
    try:
        data = json.loads(
            text,
            parse_constant=_no_constant,
            parse_float=_no_constant,
            parse_int=lambda s: int(s) if len(s) <= 12 else _no_constant(f"a {len(s)}-digit number"),
        )
    except (json.JSONDecodeError, RecursionError) as e:
        raise ActionError(f"actions must be a JSON list of 7-int lists, {_EXAMPLE}: {str(e)[:120]}") from None
    grammar = ActionGrammar.for_actions(codec.upper)
    if (
        not isinstance(data, list)
        or not data
        or not all(isinstance(a, list) and len(a) == grammar.arity for a in data)
    ):
        raise ActionError(f"actions must be a non-empty JSON list of 7-int lists, {_EXAMPLE}")
    for a in data:
        bad = [v for v in a if isinstance(v, bool) or not isinstance(v, int) or abs(v) > 10**9]
        if bad:
            raise ActionError(
                f"every value of an action must be an integer bin, got {str(bad[0])[:40]} in "
                f"{str(a)[:120]}; {_EXAMPLE}"
            )
    for a in data:
        problems = grammar.problems(a)
        if problems:
            raise ActionError(f"{problems[0].message}; valid: {codec.range_text()}")
    return [tuple(a) for a in data]


@dataclass
class RobotSession:
    """One dashboard's robot: the XArmRobot, its execution thread and what it last planned."""

    robot: Any = None
    thread: threading.Thread | None = None
    planned: list[Any] = field(default_factory=list)
    result: str = ""
    # What happened, newest last, bounded: the status line shows only the current state.
    events: deque[tuple[float, str]] = field(default_factory=lambda: deque(maxlen=EVENT_LOG_SIZE))
    _seen_message: str = ""

    @property
    def busy(self) -> bool:
        return self.thread is not None and self.thread.is_alive()

    def note(self, text: str) -> None:
        if text and (not self.events or self.events[-1][1] != text):
            self.events.append((time.time(), text))


def connect(s: RobotSession, ip: str, dry_run: bool, auth_enabled: bool, api: Any = None) -> str:
    from dr_core.robots.safety import SafetyConfig
    from dr_core.robots.xarm import XArmConfig, XArmRobot

    if not dry_run and not auth_enabled:
        raise DRError(
            "real-robot control needs a login: restart the dashboard with --auth user:password; "
            "until then only dry runs (commands logged, nothing sent) are allowed"
        )
    if s.busy:
        raise DRError("the robot is executing; stop it first")
    if s.robot is not None:
        s.robot.disconnect()
    s.robot = XArmRobot(XArmConfig(ip=ip.strip() or None), SafetyConfig(dry_run=bool(dry_run)), api=api)
    s.robot.connect()
    s.planned, s.result, s._seen_message = [], "", ""
    s.note(f"connected to {ip.strip() or 'no robot (offline)'}{' in dry run' if dry_run else ''}")
    return status_text(s)


def status_text(s: RobotSession) -> str:
    """The robot's current state, one line; what happened goes to :func:`event_log`."""
    if s.robot is None:
        return "not connected"
    st = s.robot.status()
    if st.message != s._seen_message:  # the robot's own news (armed, stopped, connection lost)
        s._seen_message = st.message
        s.note(st.message)
    link = "offline (no robot)" if s.robot.offline else "connected" if st.connected else "NOT CONNECTED"
    parts = [
        f"**{st.name}**: {link}",
        "DRY RUN (nothing is sent)" if st.dry_run else "REAL MOTION",
        "armed" if st.armed else "not armed",
    ]
    if st.stop_requested:
        parts.append(f"stopped: {st.stop_reason}")
    elif st.moving or s.busy:
        parts.append("executing")
    if st.error_code or st.warn_code:
        parts.append(f"controller error {st.error_code}, warning {st.warn_code} (inspect, then clear)")
    return " · ".join(parts)


def event_log(s: RobotSession) -> str:
    """The last :data:`EVENT_LOG_SIZE` events, newest first (markdown)."""
    if not s.events:
        return ""
    rows = [f"- {time.strftime('%H:%M:%S', time.localtime(t))} {text}" for t, text in reversed(s.events)]
    return "\n".join(rows)


def preview(
    s: RobotSession, codec: ActionCodec, actions_text: str
) -> tuple[list[list[Any]], list[tuple[Any, Any]]]:
    """The safety-checked moves (table rows) and their poses (for the 3D preview); sends nothing."""
    if s.robot is None:
        raise DRError("connect first (leave the IP empty for an offline dry run)")
    targets = [codec.decode(a) for a in parse_actions_text(actions_text, codec)]
    s.planned = s.robot.plan(targets)
    rows = [
        [
            i + 1,
            "({:.3f}, {:.3f}, {:.3f})".format(*m.position),
            m.clip_message() or "",
            "({:.0f}, {:.0f}, {:.0f})".format(*m.rpy_deg),
            "open" if m.gripper_open else "closed",
            f"{m.speed_m_s:.3f}",
        ]
        for i, m in enumerate(s.planned)
    ]
    return rows, [(m.position, m.quat_wxyz) for m in s.planned]


def arm(s: RobotSession, confirmed: bool) -> str:
    if s.robot is None:
        raise DRError("connect first")
    if not s.planned:
        raise DRError("preview the actions first: arming confirms a motion you have seen")
    if not confirmed:
        raise DRError("tick 'the workspace is clear and I checked the preview' to arm")
    s.robot.arm(confirm=True)
    return status_text(s)


def execute(s: RobotSession) -> str:
    if s.robot is None or not s.planned:
        raise DRError("connect and preview first")
    if s.busy:
        raise DRError("already executing")
    targets = [(m.position, m.quat_wxyz, m.gripper_open) for m in s.planned]

    def work() -> None:
        try:
            sent = s.robot.execute(targets)
            stopped = any(c.status == "stopped" for c in sent)
            s.result = f"{'stopped after' if stopped else 'done:'} {len(sent)} of {len(targets)} moves"
        except DRError as e:
            s.result = f"refused: {e}"
        s.note(s.result)

    s.result = ""
    s.note(f"executing {len(targets)} move(s)")
    s.thread = threading.Thread(target=work, name="xarm-execute", daemon=True)
    s.thread.start()
    return status_text(s)


def stop(s: RobotSession) -> str:
    if s.robot is None:
        return "not connected"
    s.robot.stop("stop button")
    return status_text(s)


def log_rows(s: RobotSession, limit: int = 200) -> list[list[Any]]:
    if s.robot is None:
        return []
    rows = []
    for r in s.robot.log.records()[-limit:]:
        when = time.strftime("%H:%M:%S", time.localtime(r.time))
        rows.append(
            [
                when,
                r.command,
                "sent" if r.sent else "logged only (dry run)" if r.dry_run else "not sent",
                json.dumps(dict(r.params)),
                r.note,
            ]
        )
    return rows
