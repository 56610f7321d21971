"""A UFACTORY xArm6 (xarm-python-sdk's ``XArmAPI``) behind the :class:`~dr_core.robots.base.Robot`
interface, with the safety rules of :mod:`dr_core.robots.safety` enforced on every command.

Units are converted here and only here: dr_core speaks metres and ``quat_wxyz``; the SDK speaks
millimetres and roll/pitch/yaw degrees (fixed-axis X-Y-Z, scipy's ``"xyz"``), and gripper pulses
(xArm Gripper: 0 closed .. 850 open).

Flow: ``connect()`` (reads state; sends no motion) -> preview with ``plan(actions)`` ->
``arm(confirm=True)`` -> ``send_action`` / ``execute`` -> ``stop()`` from any thread at any time ->
``disconnect()``. With ``SafetyConfig(dry_run=True)`` (the default) every command is logged and
none is sent, except a stop.
"""

from __future__ import annotations

import threading
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from dr_core.data.records import ObjectState, Pose, QuatWXYZ, Vec3, normalize_quat_wxyz
from dr_core.envs.base import ActionLike, CameraObs, Observation, as_target
from dr_core.exceptions import ConfigError
from dr_core.robots.base import RobotStatus, SentCommand
from dr_core.robots.exceptions import (
    ControllerError,
    RobotBackendNotInstalledError,
    RobotConnectionError,
    RobotError,
    SafetyError,
    StoppedError,
)
from dr_core.robots.log import CommandLog
from dr_core.robots.safety import SafetyConfig, SafetyGate, clip_to_workspace

# Commands that never move the arm and stay allowed after a stop (clearing an error after an
# inspection); every other state-changing command is refused once a stop is requested.
_ALLOWED_AFTER_STOP = frozenset({"clean_error", "clean_warn"})

# SDK return codes (xarm/x3/code.py APIState) the robot reacts to.
CODE_OK, CODE_NOT_CONNECTED, CODE_NOT_READY, CODE_EMERGENCY_STOP = 0, -1, -2, -9
CODE_HAS_ERROR, CODE_HAS_WARN, CODE_STATE_NOT_READY = 1, 2, 9
STATE_MOVING, STATE_STOPPED = 1, 4
XARM_GRIPPER_MAX_SPEED_RPM = 5000
INSTALL_HELP = "pip install xarm-python-sdk  (or: pip install 'decompose-recompose[xarm]')"


def quat_wxyz_to_rpy_deg(quat_wxyz: Sequence[float]) -> tuple[float, float, float]:
    """Our quaternion -> the xArm's roll, pitch, yaw in degrees (fixed axes X, Y, Z)."""
    w, x, y, z = normalize_quat_wxyz(quat_wxyz)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gimbal lock at pitch +-90 is fine: the pose is still exact
        rpy = Rotation.from_quat([x, y, z, w]).as_euler("xyz", degrees=True)
    return tuple(float(v) for v in rpy)  # type: ignore[return-value]


def rpy_deg_to_quat_wxyz(rpy_deg: Sequence[float]) -> QuatWXYZ:
    """The xArm's roll, pitch, yaw (degrees) -> our ``quat_wxyz``."""
    x, y, z, w = Rotation.from_euler("xyz", list(rpy_deg), degrees=True).as_quat()
    return normalize_quat_wxyz((w, x, y, z))


def load_xarm_sdk() -> Any:
    """``xarm.wrapper.XArmAPI``, imported on demand (the SDK prints its version on import)."""
    try:
        from xarm.wrapper import XArmAPI
    except ImportError as e:
        raise RobotBackendNotInstalledError(f"the xArm SDK is not installed: {INSTALL_HELP} ({e})") from None
    return XArmAPI


@dataclass(frozen=True, kw_only=True)
class XArmConfig:
    """How to reach and drive the arm (limits live in :class:`SafetyConfig`).

    Args:
        ip: the control box address; None runs an offline dry run (no robot needed).
        speed_m_s, acc_m_s2: requested TCP speed / acceleration (capped by the safety config).
        gripper: an xArm Gripper is mounted; its pulses for open / closed and speed (r/min).
        home_position, home_quat_wxyz: the pose an offline dry run starts from.
    """

    ip: str | None = None
    name: str = "xarm6"
    dof: int = 6
    speed_m_s: float = 0.05
    acc_m_s2: float = 0.5
    gripper: bool = True
    gripper_open_pulse: int = 850
    gripper_closed_pulse: int = 0
    gripper_speed_rpm: int = 1500
    gripper_wait_s: float = 2.0
    home_position: Vec3 = (0.35, 0.0, 0.30)
    home_quat_wxyz: QuatWXYZ = (0.0, 1.0, 0.0, 0.0)  # tool pointing down

    def __post_init__(self) -> None:
        if self.dof not in (5, 6, 7):
            raise ConfigError(f"dof must be 5, 6 or 7 (xArm5/6/7), got {self.dof}")
        if not (self.speed_m_s > 0 and self.acc_m_s2 > 0):
            raise ConfigError(
                f"speed_m_s and acc_m_s2 must be positive, got {self.speed_m_s}, {self.acc_m_s2}"
            )
        if not 0 < self.gripper_speed_rpm <= XARM_GRIPPER_MAX_SPEED_RPM:
            raise ConfigError(
                f"gripper_speed_rpm must be in (0, {XARM_GRIPPER_MAX_SPEED_RPM}], "
                f"got {self.gripper_speed_rpm}"
            )
        if self.gripper_open_pulse == self.gripper_closed_pulse:
            raise ConfigError("gripper_open_pulse and gripper_closed_pulse must differ")


@dataclass(frozen=True, kw_only=True)
class PlannedMove:
    """One target after the safety rules, in both unit systems (for a preview before motion)."""

    requested_position: Vec3
    position: Vec3  # metres, clipped into the workspace
    quat_wxyz: QuatWXYZ
    gripper_open: bool
    clipped_axes: tuple[str, ...]
    position_mm: Vec3
    rpy_deg: tuple[float, float, float]
    speed_m_s: float
    acc_m_s2: float
    gripper_pulse: int

    @property
    def clipped(self) -> bool:
        return bool(self.clipped_axes)

    def clip_message(self) -> str:
        if not self.clipped_axes:
            return ""
        req = ", ".join(f"{v:.3f}" for v in self.requested_position)
        got = ", ".join(f"{v:.3f}" for v in self.position)
        return f"target ({req}) m clipped on {'/'.join(self.clipped_axes)} to ({got}) m"

    def to_dict(self) -> dict[str, Any]:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


Locator = Callable[[Any], Mapping[str, ObjectState]]


class _StopBeforeSend(StoppedError):
    """A stop arrived after a command was checked and before it reached the SDK."""

    def __init__(self, command: str, reason: str):
        super().__init__(f"stop requested ({reason or 'stop'}) before {command} reached the xArm")


class XArmRobot:
    """An xArm6 as a :class:`~dr_core.robots.base.Robot`; see the module docstring for the flow.

    Args:
        api: an ``XArmAPI``-like object (tests pass a fake); default: built from ``config.ip``.
        camera: an :class:`~dr_core.robots.camera.RGBDCamera` read by ``get_observation``.
        locate_objects: ``frame -> {name: ObjectState}`` (a detector or manual points).
    """

    def __init__(
        self,
        config: XArmConfig | None = None,
        safety: SafetyConfig | None = None,
        *,
        api: Any = None,
        camera: Any = None,
        locate_objects: Locator | None = None,
        log: CommandLog | None = None,
    ):
        self.config = config or XArmConfig()
        self.safety = safety or SafetyConfig()
        self.log = log or CommandLog()
        self.camera = camera
        self.locate_objects = locate_objects
        self._api = api
        self._gate = SafetyGate()
        self._motion = threading.Lock()
        # Held while checking the stop flag and handing a command to the SDK, and while stop()
        # raises the flag: a command is either on its way before the stop, or refused.
        self._sdk = threading.RLock()
        self._callbacks_registered = False
        self._sim_position: Vec3 = self.config.home_position
        self._sim_quat: QuatWXYZ = normalize_quat_wxyz(self.config.home_quat_wxyz)
        self._gripper_open: bool | None = None
        self._message = ""

    # -- connection -------------------------------------------------------------------------
    @property
    def offline(self) -> bool:
        """True for a dry run with no controller at all (``ip=None`` and no api)."""
        return self._api is None and self.config.ip is None

    def connect(self) -> None:
        """Open the connection and read the controller's error state (no motion is sent)."""
        if self.offline:
            if not self.safety.dry_run:
                raise ConfigError(
                    "real motion needs XArmConfig(ip=...); only a dry run works without a robot"
                )
            self.log.add("connect", {"ip": None}, note="offline dry run: no robot")
            return
        if self._api is None:
            self._api = load_xarm_sdk()(self.config.ip, do_not_open=True, is_radian=False)
        api = self._api
        if not self._callbacks_registered:
            api.register_connect_changed_callback(self._on_connect_changed)
            api.register_error_warn_changed_callback(self._on_error_warn)
            self._callbacks_registered = True
        try:
            api.connect()
        except Exception as e:  # the SDK raises on unreachable hosts
            raise RobotConnectionError(self._unreachable(f"{type(e).__name__}: {e}")) from None
        self.log.add(
            "connect", {"ip": self.config.ip}, sent=True, code=0 if api.connected else CODE_NOT_CONNECTED
        )
        if not api.connected:
            raise RobotConnectionError(self._unreachable("no connection"))
        self._gate.connected = True
        code, codes = self._read("get_err_warn_code")
        err, warn = (int(codes[0]), int(codes[1])) if code == CODE_OK else (0, 0)
        self._gate.set_error(err, warn)  # surfaced in status(); never cleared here

    def _unreachable(self, why: str) -> str:
        return (
            f"cannot reach the xArm at {self.config.ip} ({why}): check the control box is on, the "
            "network (ping it), and that no other program (UFactory Studio) holds the connection"
        )

    def disconnect(self) -> None:
        """Disarm and close the connection (a motion in progress is stopped first)."""
        if self._motion.locked():
            self.stop("disconnect during a motion")
        self._gate.disarm()
        if self._api is not None:
            if self._callbacks_registered:
                self._api.release_connect_changed_callback(self._on_connect_changed)
                self._api.release_error_warn_changed_callback(self._on_error_warn)
                self._callbacks_registered = False
            # Also after a lost connection: it stops the SDK's report threads.
            self._api.disconnect()
            self.log.add("disconnect", sent=True)
        self._gate.connected = False

    def __enter__(self) -> XArmRobot:
        self.connect()
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        if exc_type is not None and self._motion.locked():
            self.stop(f"leaving the robot context on {getattr(exc_type, '__name__', exc_type)}")
        self.disconnect()

    def _on_connect_changed(self, data: Mapping[str, Any]) -> None:
        # SDK thread: a lost connection stops and disarms at once; reconnect + arm to go on.
        if not data.get("connected", True):
            self._gate.connected = False
            self._gate.request_stop("connection to the xArm lost")
            self._message = "connection lost"

    def _on_error_warn(self, data: Mapping[str, Any]) -> None:
        err, warn = int(data.get("error_code", 0) or 0), int(data.get("warn_code", 0) or 0)
        self._gate.set_error(err, warn)
        if err:
            self._message = f"controller error {err}"

    # -- arming, stop, errors ---------------------------------------------------------------
    def arm(self, confirm: bool = False) -> None:
        """Allow motion. ``confirm`` must be True: the caller affirms the workspace is clear and
        the predicted motion was previewed. Also clears a latched stop."""
        if not self.safety.dry_run and not self._gate.connected:
            raise RobotConnectionError("cannot arm: the robot is not connected; call connect() first")
        self._gate.arm(confirm)
        try:
            self._write("motion_enable", {"enable": True})
            self._write("set_mode", {"mode": 0})  # position control
            self._write("set_state", {"state": 0})  # ready to move
            if self.config.gripper:
                self._write("set_gripper_mode", {"mode": 0})
                self._write("set_gripper_enable", {"enable": True})
                self._write("set_gripper_speed", {"speed": self.config.gripper_speed_rpm})
        except RobotError:
            self._gate.disarm()
            raise
        self._message = "armed (dry run)" if self.safety.dry_run else "armed"

    def disarm(self) -> None:
        """Refuse further motion (does not stop a motion already sent: use stop())."""
        self._gate.disarm()
        self._message = "disarmed"

    def stop(self, reason: str = "stop requested") -> None:
        """Stop now, from any thread: latches until ``arm(confirm=True)``.

        It is the one command a dry run still sends (when connected): stopping is always safe.
        """
        # Wait briefly for a command already inside the SDK, so none starts after the flag; a
        # hung SDK call must not delay the stop, so raise it regardless after 0.5 s.
        got = self._sdk.acquire(timeout=0.5)
        try:
            self._gate.request_stop(reason)
        finally:
            if got:
                self._sdk.release()
        self._message = f"stopped: {reason}"
        if self._api is not None and self._gate.connected:
            try:
                self._api.emergency_stop()
                self.log.add("emergency_stop", {"reason": reason}, sent=True, code=0)
            except Exception as e:  # fall back to the plain stop state
                self.log.add("emergency_stop", {"reason": reason}, sent=True, note=f"failed: {e}")
                self._api.set_state(state=STATE_STOPPED)
                self.log.add("set_state", {"state": STATE_STOPPED}, sent=True)
        else:
            self.log.add("emergency_stop", {"reason": reason}, note="no connection: nothing to stop")

    def clear_error(self, confirm: bool = False) -> None:
        """Clear the controller's error after a person has inspected the robot; then arm again."""
        if confirm is not True:
            raise SafetyError(
                "clear_error needs confirm=True after inspecting the robot and the cause of the error"
            )
        self._write("clean_error", {})
        self._write("clean_warn", {})
        if self._api is not None and not self.safety.dry_run:
            code, codes = self._read("get_err_warn_code")
            self._gate.set_error(*(codes if code == CODE_OK else (0, 0)))
        else:
            self._gate.set_error(0, 0)
        self._gate.disarm()

    def status(self) -> RobotStatus:
        """A snapshot for a dashboard: connection, armed, stop, controller codes, last message."""
        connected = self._gate.connected and (
            self._api is None or bool(getattr(self._api, "connected", False))
        )
        return RobotStatus(
            name=self.config.name,
            connected=connected,
            armed=self._gate.armed,
            dry_run=self.safety.dry_run,
            moving=self._motion.locked(),
            stop_requested=self._gate.stop_requested,
            stop_reason=self._gate.stop_reason,
            error_code=self._gate.error_code,
            warn_code=self._gate.warn_code,
            message=self._message,
        )

    # -- SDK access -------------------------------------------------------------------------
    def _write(
        self, command: str, params: Mapping[str, Any], *, clipped: bool = False, note: str = ""
    ) -> int | None:
        """Log one state-changing SDK command and send it unless this is a dry run."""
        if self.safety.dry_run or self._api is None:
            self.log.add(command, params, dry_run=True, clipped=clipped, note=note)
            return None
        try:
            with self._sdk:
                # The last check, right before the SDK: a stop that came in while this command
                # was being planned, guarded or logged wins.
                if self._gate.stop_requested and command not in _ALLOWED_AFTER_STOP:
                    raise _StopBeforeSend(command, self._gate.stop_reason)
                result = getattr(self._api, command)(**params)
        except _StopBeforeSend as e:
            self.log.add(command, params, clipped=clipped, note=f"not sent: {e}")
            raise
        except Exception as e:
            self.log.add(
                command, params, sent=True, clipped=clipped, note=f"SDK raised {type(e).__name__}: {e}"
            )
            raise RobotError(f"xArm {command} failed: {type(e).__name__}: {e}") from None
        code = result[0] if isinstance(result, tuple | list) else result
        code = CODE_OK if code is None else int(code)
        self.log.add(command, params, sent=True, code=code, clipped=clipped, note=note)
        self._check_code(command, code)
        return code

    def _read(self, method: str, **kwargs: Any) -> tuple[int, Any]:
        result = getattr(self._api, method)(**kwargs)
        code, value = (result[0], result[1]) if isinstance(result, tuple | list) else (result, None)
        if code == CODE_NOT_CONNECTED:
            self._check_code(method, code)
        return int(code), value

    def _check_code(self, command: str, code: int) -> None:
        if code in (CODE_OK, CODE_HAS_WARN):
            return
        if code == CODE_NOT_CONNECTED:
            self._gate.connected = False
            self._gate.request_stop("connection to the xArm lost")
            raise RobotConnectionError(f"xArm {command}: not connected (code -1); reconnect, then arm again")
        if code == CODE_HAS_ERROR:
            c, codes = self._read("get_err_warn_code")
            err, warn = (int(codes[0]), int(codes[1])) if c == CODE_OK else (-1, 0)
            self._gate.set_error(err, warn)
            raise ControllerError(
                f"xArm {command}: the controller has error {err} (warn {warn}); inspect the robot, then "
                "clear_error(confirm=True) and arm again",
                err,
                warn,
            )
        if code == CODE_EMERGENCY_STOP:
            self._gate.request_stop("the controller is in the stop state")
            raise StoppedError(
                f"xArm {command}: the controller is stopped (code -9); arm(confirm=True) to resume"
            )
        if code in (CODE_NOT_READY, CODE_STATE_NOT_READY):
            self._gate.disarm()
            raise RobotError(f"xArm {command}: the arm is not ready (code {code}); arm(confirm=True) again")
        raise RobotError(f"xArm {command} failed with SDK code {code} (see the SDK's xarm_api_code.md)")

    # -- planning (pure) --------------------------------------------------------------------
    def plan_move(self, action: ActionLike) -> PlannedMove:
        """Apply the safety rules to one target without sending anything."""
        pos, quat, grip = as_target(action)
        clip = clip_to_workspace(pos, self.safety)
        quat_t = normalize_quat_wxyz(quat)
        return PlannedMove(
            requested_position=clip.requested,
            position=clip.position,
            quat_wxyz=quat_t,
            gripper_open=grip,
            clipped_axes=clip.axes,
            position_mm=tuple(v * 1000.0 for v in clip.position),  # type: ignore[arg-type]
            rpy_deg=quat_wxyz_to_rpy_deg(quat_t),
            speed_m_s=min(self.config.speed_m_s, self.safety.max_speed_m_s),
            acc_m_s2=min(self.config.acc_m_s2, self.safety.max_acc_m_s2),
            gripper_pulse=self.config.gripper_open_pulse if grip else self.config.gripper_closed_pulse,
        )

    def plan(self, actions: Sequence[ActionLike]) -> list[PlannedMove]:
        """Every target of a predicted plan after the safety rules (for a preview before arming)."""
        return [self.plan_move(a) for a in actions]

    def _guard(self, params: Mapping[str, float]) -> None:
        # Defence in depth: the last check before the SDK, whatever the code above did.
        lo, hi = np.array(self.safety.workspace_min) * 1000.0, np.array(self.safety.workspace_max) * 1000.0
        p = np.array([params["x"], params["y"], params["z"]], dtype=float)
        if not (np.all(np.isfinite(p)) and np.all(p >= lo - 1e-9) and np.all(p <= hi + 1e-9)):
            raise SafetyError(
                f"refused: target {p.tolist()} mm is outside the workspace {lo.tolist()}..{hi.tolist()} mm"
            )
        if not params["speed"] <= self.safety.max_speed_m_s * 1000.0 + 1e-9:
            raise SafetyError(
                f"refused: speed {params['speed']} mm/s over the cap {self.safety.max_speed_m_s * 1000} mm/s"
            )
        if not params["mvacc"] <= self.safety.max_acc_m_s2 * 1000.0 + 1e-9:
            raise SafetyError(f"refused: acceleration {params['mvacc']} mm/s^2 over the cap")

    # -- motion -----------------------------------------------------------------------------
    def send_action(self, action: ActionLike) -> SentCommand:
        """Move to one absolute target, then set the gripper; returns what was really sent."""
        move = self.plan_move(action)
        self._gate.require_motion(needs_connection=not self.safety.dry_run)
        if not self._motion.acquire(blocking=False):
            raise SafetyError("another motion is in progress; wait for it or stop() it")
        try:
            self._check_step(move)
            status = self._move_arm(move)
            if status != "stopped" and self.config.gripper and move.gripper_open != self._gripper_open:
                status = self._move_gripper(move)
        except _StopBeforeSend:
            status = "stopped"  # nothing more was sent; the stop is latched
        finally:
            self._motion.release()
        return SentCommand(
            position=move.position,
            quat_wxyz=move.quat_wxyz,
            gripper_open=move.gripper_open,
            requested_position=move.requested_position,
            clipped_axes=move.clipped_axes,
            speed_m_s=move.speed_m_s,
            acc_m_s2=move.acc_m_s2,
            status=status,
            dry_run=self.safety.dry_run,
            message=move.clip_message() or ("" if status != "stopped" else self._gate.stop_reason),
        )

    def execute(self, actions: Sequence[ActionLike]) -> list[SentCommand]:
        """Send a plan's targets in order; ends early (and returns) when a stop interrupts."""
        done = []
        for a in actions:
            sent = self.send_action(a)
            done.append(sent)
            if sent.status == "stopped":
                break
        return done

    def _check_step(self, move: PlannedMove) -> None:
        if self.safety.max_step_m is None:
            return
        here = np.array(self._current_position())
        step = float(np.linalg.norm(np.array(move.position) - here))
        if step > self.safety.max_step_m:
            raise SafetyError(
                f"refused: a {step:.3f} m move is longer than max_step_m={self.safety.max_step_m} m"
            )

    def _current_position(self) -> Vec3:
        if self._api is None or self.safety.dry_run and not self._gate.connected:
            return self._sim_position
        code, pose = self._read("get_position", is_radian=False)
        if code != CODE_OK:
            raise RobotError(f"cannot read the arm's position (SDK code {code})")
        return tuple(float(v) / 1000.0 for v in pose[:3])  # type: ignore[return-value]

    def _move_arm(self, move: PlannedMove) -> str:
        x, y, z = move.position_mm
        roll, pitch, yaw = move.rpy_deg
        params = {
            "x": x, "y": y, "z": z, "roll": roll, "pitch": pitch, "yaw": yaw,
            "speed": move.speed_m_s * 1000.0, "mvacc": move.acc_m_s2 * 1000.0,
            "is_radian": False, "wait": False,
        }  # fmt: skip
        self._guard(params)
        self._write("set_position", params, clipped=move.clipped, note=move.clip_message())
        if self.safety.dry_run:
            self._sim_position, self._sim_quat = move.position, move.quat_wxyz
            return "dry_run"
        return self._wait_until_still(self.safety.move_timeout_s)

    def _move_gripper(self, move: PlannedMove) -> str:
        params = {"pos": move.gripper_pulse, "wait": False, "speed": self.config.gripper_speed_rpm}
        self._write("set_gripper_position", params)
        self._gripper_open = move.gripper_open
        if self.safety.dry_run:
            return "dry_run"
        # The fingers stop early on an object, so "done" is "no longer moving", not "at target".
        start, last, still_since = time.monotonic(), None, None
        while time.monotonic() - start < self.config.gripper_wait_s:
            if self._gate.stop_requested:
                return "stopped"
            code, pos = self._read("get_gripper_position")
            now = time.monotonic()
            if code == CODE_OK and pos is not None:
                if abs(float(pos) - move.gripper_pulse) < 10:
                    return "done"
                if last is not None and abs(float(pos) - last) < 2:
                    still_since = still_since or now
                    if now - still_since >= self.safety.settle_s:
                        return "done"
                else:
                    still_since = None
                last = float(pos)
            self._gate.wait_stop(self.safety.poll_s)
        return "done"

    def _wait_until_still(self, timeout: float) -> str:
        """Poll the controller until the move ends, checking stop, errors and the connection."""
        api = self._api
        start, still_since = time.monotonic(), None
        while True:
            if not api.connected:
                self._gate.connected = False
                self._gate.request_stop("connection to the xArm lost during a move")
                raise RobotConnectionError(
                    "connection to the xArm lost during a move; reconnect, inspect, arm again"
                )
            err = int(api.error_code or 0)
            if err:
                self._gate.set_error(err, int(api.warn_code or 0))
                raise ControllerError(
                    f"the controller reported error {err} during a move; the arm stopped. Inspect the robot, "
                    "then clear_error(confirm=True) and arm again",
                    err,
                    int(api.warn_code or 0),
                )
            if self._gate.stop_requested:
                return "stopped"  # stop() already sent the SDK's stop
            state = api.state
            if state == STATE_STOPPED:
                self._gate.request_stop("the controller stopped the motion (stop button or another client)")
                return "stopped"
            now = time.monotonic()
            if state == STATE_MOVING:
                still_since = None
            else:
                still_since = still_since or now
                if now - still_since >= self.safety.settle_s:
                    return "done"
            if now - start > timeout:
                self.stop(f"move did not finish within {timeout:g} s")
                raise RobotError(f"the move did not finish within {timeout:g} s and was stopped")
            self._gate.wait_stop(self.safety.poll_s)

    # -- observation ------------------------------------------------------------------------
    def get_observation(self) -> Observation:
        """Pose (metres, quat_wxyz), gripper, joints, and camera + object positions if configured."""
        misc: dict[str, Any] = {"dry_run": self.safety.dry_run}
        if self._api is None or not self._gate.connected:
            if not self.offline:
                raise RobotConnectionError("not connected; call connect() first")
            pose = Pose(position=self._sim_position, quat_wxyz=self._sim_quat)
            gripper_open = True if self._gripper_open is None else self._gripper_open
            joints: tuple[float, ...] = ()
            misc["simulated"] = True
        else:
            code, p = self._read("get_position", is_radian=False)
            if code != CODE_OK:
                raise RobotError(f"cannot read the arm's pose (SDK code {code})")
            pose = Pose(
                position=tuple(float(v) / 1000.0 for v in p[:3]), quat_wxyz=rpy_deg_to_quat_wxyz(p[3:6])
            )
            misc["tcp_mm_rpy_deg"] = [float(v) for v in p[:6]]
            code, angles = self._read("get_servo_angle", is_radian=True)
            joints = tuple(float(a) for a in angles[: self.config.dof]) if code == CODE_OK else ()
            gripper_open = True
            if self.config.gripper:
                code, g = self._read("get_gripper_position")
                if code == CODE_OK and g is not None:
                    lo, hi = self.config.gripper_closed_pulse, self.config.gripper_open_pulse
                    opening = (float(g) - lo) / (hi - lo)
                    misc["gripper_opening"] = opening
                    gripper_open = opening > 0.5
        cameras: dict[str, CameraObs] = {}
        objects: dict[str, ObjectState] = {}
        if self.camera is not None:
            frame = self.camera.read()
            cameras[getattr(self.camera, "name", "front")] = CameraObs(rgb=frame.rgb, depth=frame.depth_m)
            if self.locate_objects is not None:
                objects = dict(self.locate_objects(frame))
        return Observation(
            gripper_pose=pose,
            gripper_open=gripper_open,
            joint_positions=joints,
            joint_velocities=(),
            objects=objects,
            cameras=cameras,
            misc=misc,
        )
