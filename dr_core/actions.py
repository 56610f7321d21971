"""The action codec of the paper's appendix: continuous end-effector pose <-> 7 ints.

``[ix, iy, iz, iroll, ipitch, iyaw, gripper]``:

- Translation: the workspace box [bounds_min, bounds_max] is cut into V bins per axis,
  ``i = floor((p - b_min) / r)`` with ``r = (b_max - b_min) / V``, clipped to [0, V-1];
  decoding returns the voxel centre ``b_min + r * i + r / 2`` (appendix eqs. for translation).
- Rotation: the quaternion becomes Euler angles in degrees with scipy's
  ``Rotation.as_euler("xyz", degrees=True)`` (extrinsic x-y-z, i.e. roll, pitch, yaw about the
  fixed world axes; pitch lies in [-90, 90]). Each angle is binned with Delta degrees,
  ``k = floor((theta + 180) / Delta)``, clipped to [0, 360/Delta - 1]; decoding returns
  ``theta = Delta * k - 180`` and the normalised quaternion of those angles.
  ``rotation_rounding="round"`` bins as X-ICM's code does instead, ``k = round((theta + 180) /
  Delta)`` (numpy's ``np.around``) with 360/Delta wrapping to 0: decoding then returns the angle
  the bin is centred on, halving the mean error; the paper's appendix floors (the default).
- Gripper: 1 = open, 0 = closed.

Two deliberate details, both so that ``encode(decode(a)) == a``:

- +180 degrees is the same angle as -180 degrees, so roll and yaw are wrapped into
  [-180, 180) before binning (otherwise +180 would clip into the last bin, a 5 degree error).
- Decoding returns a bin's lower edge, and float error in the Euler round trip can land a hair
  below it; an angle within ``EDGE_EPS`` bins of an edge is counted in the bin above.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from dr_core.action_text import ActionGrammar
from dr_core.data.records import Action, DiscreteAction, QuatWXYZ, Vec3, normalize_quat_wxyz
from dr_core.exceptions import ActionError, ConfigError

EULER_SEQ = "xyz"  # scipy convention: extrinsic rotations about x, then y, then z
EDGE_EPS = 1e-6  # in bins; far above float error (~1e-13 deg), far below a bin (5 deg)

# Workspace of the RLBench scenes used by RoboPrompt and X-ICM (metres).
RLBENCH_BOUNDS_MIN: Vec3 = (-0.3, -0.5, 0.6)
RLBENCH_BOUNDS_MAX: Vec3 = (0.7, 0.5, 1.6)

# floor: the paper's appendix; round: X-ICM's code (np.around, 72 -> 0 wrap).
ROTATION_ROUNDINGS: tuple[str, ...] = ("floor", "round")
ROTATION_ROUNDING_HELP = (
    "rotation binning: floor (the paper's appendix, k = floor((deg + 180) / 5)) or round "
    "(X-ICM's code: np.around, 72 wraps to 0)"
)


def quat_wxyz_to_xyzw(q: Sequence[float]) -> tuple[float, float, float, float]:
    return (float(q[1]), float(q[2]), float(q[3]), float(q[0]))


def quat_xyzw_to_wxyz(q: Sequence[float]) -> QuatWXYZ:
    return (float(q[3]), float(q[0]), float(q[1]), float(q[2]))


def _is_integer(v: object) -> bool:
    if isinstance(v, bool):
        return False
    if isinstance(v, int | np.integer):
        return True
    return isinstance(v, float | np.floating) and float(v).is_integer()


class ActionCodec:
    """Encode end-effector targets to the LLM's 7 ints and back (paper appendix).

    Args:
        bounds_min, bounds_max: the workspace box in metres (no default: a box that is not the
            data's clips every action; :meth:`rlbench` is the paper's).
        voxels: V, bins per translation axis (paper: 100).
        rot_step_deg: Delta, the rotation bin width in degrees (paper: 5); must divide 360.
        rotation_rounding: ``floor`` (the paper's appendix) or ``round`` (X-ICM's code).
    """

    def __init__(
        self,
        bounds_min: Sequence[float],
        bounds_max: Sequence[float],
        voxels: int = 100,
        rot_step_deg: float = 5,
        rotation_rounding: str = "floor",
    ):
        if rotation_rounding not in ROTATION_ROUNDINGS:
            raise ConfigError(
                f"rotation_rounding must be one of {', '.join(ROTATION_ROUNDINGS)}, got {rotation_rounding!r}"
            )
        self.rotation_rounding = rotation_rounding
        self.bounds_min = np.asarray(bounds_min, dtype=float)
        self.bounds_max = np.asarray(bounds_max, dtype=float)
        if self.bounds_min.shape != (3,) or self.bounds_max.shape != (3,):
            raise ConfigError("bounds_min and bounds_max must each have 3 values (x, y, z)")
        if not np.all(self.bounds_max > self.bounds_min):
            raise ConfigError(
                f"bounds_max must exceed bounds_min on every axis, got min={self.bounds_min.tolist()} "
                f"max={self.bounds_max.tolist()}"
            )
        if int(voxels) != voxels or voxels < 1:
            raise ConfigError(f"voxels must be a positive integer, got {voxels}")
        rot_bins = 360.0 / rot_step_deg if rot_step_deg > 0 else 0.0
        if rot_step_deg <= 0 or abs(rot_bins - round(rot_bins)) > 1e-9:
            raise ConfigError(f"rot_step_deg must be positive and divide 360, got {rot_step_deg}")
        self.voxels = int(voxels)
        self.rot_step_deg = float(rot_step_deg)
        self.rot_bins = int(round(rot_bins))
        self.resolution = (self.bounds_max - self.bounds_min) / self.voxels

    def __repr__(self) -> str:
        return (
            f"ActionCodec(bounds_min={self.bounds_min.tolist()}, bounds_max={self.bounds_max.tolist()}, "
            f"voxels={self.voxels}, rot_step_deg={self.rot_step_deg:g}, "
            f"rotation_rounding={self.rotation_rounding!r})"
        )

    @classmethod
    def rlbench(cls, **options: Any) -> ActionCodec:
        """The paper's grid: RLBench's workspace box, with ``voxels``, ``rot_step_deg`` or
        ``rotation_rounding`` as given (else 100 voxels and 5 degrees)."""
        return cls(RLBENCH_BOUNDS_MIN, RLBENCH_BOUNDS_MAX, **options)

    def with_rounding(self, rotation_rounding: str) -> ActionCodec:
        """The same grid with another rotation binning (``floor`` or ``round``)."""
        if rotation_rounding == self.rotation_rounding:
            return self
        return ActionCodec(
            self.bounds_min, self.bounds_max, self.voxels, self.rot_step_deg, rotation_rounding
        )

    # -- ranges -----------------------------------------------------------------------------
    @property
    def upper(self) -> tuple[int, ...]:
        """Largest valid value of each of the 7 ints."""
        v, r = self.voxels - 1, self.rot_bins - 1
        return (v, v, v, r, r, r, 1)

    def range_text(self) -> str:
        v, r = self.voxels - 1, self.rot_bins - 1
        return f"[ix, iy, iz] in 0..{v}, [iroll, ipitch, iyaw] in 0..{r}, gripper 0 or 1"

    # -- translation ------------------------------------------------------------------------
    def voxelize(self, positions: np.ndarray) -> np.ndarray:
        """(N, 3) metres -> (N, 3) voxel indices, clipped into the box."""
        idx = np.floor((np.asarray(positions, dtype=float) - self.bounds_min) / self.resolution)
        return np.clip(idx, 0, self.voxels - 1).astype(np.int64)

    def voxel_centers(self, indices: np.ndarray) -> np.ndarray:
        return self.bounds_min + self.resolution * np.asarray(indices, dtype=float) + self.resolution / 2

    def is_inside(self, position: Sequence[float]) -> bool:
        p = np.asarray(position, dtype=float)
        return bool(np.all(p >= self.bounds_min) and np.all(p < self.bounds_max))

    def clip_position(self, position: Sequence[float]) -> tuple[Vec3, bool]:
        """Clip a target into the workspace; returns (clipped position, whether it moved)."""
        p = np.asarray(position, dtype=float)
        hi = np.nextafter(self.bounds_max, self.bounds_min)  # the box is half-open at the top
        c = np.clip(p, self.bounds_min, hi)
        return tuple(float(x) for x in c), bool(np.any(c != p))  # type: ignore[return-value]

    # -- rotation ---------------------------------------------------------------------------
    def rotation_bins(self, quats_wxyz: np.ndarray) -> np.ndarray:
        """(N, 4) wxyz -> (N, 3) Euler bins."""
        q = np.asarray(quats_wxyz, dtype=float).reshape(-1, 4)
        norms = np.linalg.norm(q, axis=1)
        if np.any(~np.isfinite(norms)) or np.any(norms < 1e-9):
            raise ActionError("quat_wxyz must be non-zero finite quaternions (w, x, y, z)")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # gimbal lock is expected at pitch = +-90
            euler = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_euler(EULER_SEQ, degrees=True)
        return self._angles_to_bins(euler)

    def _angles_to_bins(self, euler_deg: np.ndarray) -> np.ndarray:
        u = (np.asarray(euler_deg, dtype=float) + 180.0) / self.rot_step_deg
        if self.rotation_rounding == "round":
            k = np.around(u).astype(np.int64)  # X-ICM; a decoded angle sits on its bin's value
        else:
            k = np.floor(u + EDGE_EPS).astype(np.int64)
        # Roll and yaw are periodic: 180 deg is -180 deg. Pitch lies in [-90, 90] and is clipped.
        k[:, [0, 2]] %= self.rot_bins
        return np.clip(k, 0, self.rot_bins - 1)

    def bin_angles(self, bins: np.ndarray) -> np.ndarray:
        """Euler bins -> Euler angles (degrees), theta = Delta * k - 180."""
        return self.rot_step_deg * np.asarray(bins, dtype=float) - 180.0

    # -- whole actions ----------------------------------------------------------------------
    def encode_batch(
        self, positions: np.ndarray, quats_wxyz: np.ndarray, gripper_open: np.ndarray
    ) -> np.ndarray:
        """Vectorised encode: (N,3), (N,4), (N,) -> (N, 7) int64."""
        pos = np.asarray(positions, dtype=float).reshape(-1, 3)
        grip = np.asarray(gripper_open).reshape(-1).astype(bool).astype(np.int64)
        rot = self.rotation_bins(quats_wxyz)
        if not (len(pos) == len(rot) == len(grip)):
            raise ActionError(
                f"encode_batch needs as many positions, quaternions and gripper states; "
                f"got {len(pos)}, {len(rot)}, {len(grip)}"
            )
        return np.concatenate([self.voxelize(pos), rot, grip[:, None]], axis=1)

    def encode(
        self, position: Sequence[float], quat_wxyz: Sequence[float], gripper_open: bool
    ) -> DiscreteAction:
        """Continuous pose -> ``(ix, iy, iz, iroll, ipitch, iyaw, gripper)``."""
        p = np.asarray(position, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ActionError(f"position must be 3 finite numbers (metres), got {list(position)}")
        row = self.encode_batch(p[None], np.asarray(quat_wxyz, dtype=float)[None], np.array([gripper_open]))[
            0
        ]
        return tuple(int(v) for v in row)  # type: ignore[return-value]

    def encode_action(
        self, position: Sequence[float], quat_wxyz: Sequence[float], gripper_open: bool
    ) -> Action:
        """An :class:`Action` record holding the pose and its discrete form."""
        return Action(
            position=tuple(position),  # type: ignore[arg-type]
            quat_wxyz=normalize_quat_wxyz(quat_wxyz),
            gripper_open=bool(gripper_open),
            discrete=self.encode(position, quat_wxyz, gripper_open),
        )

    def validate(self, action: Sequence[int]) -> DiscreteAction:
        """Check a 7-int action; raise :class:`ActionError` naming the valid ranges."""
        grammar = ActionGrammar.for_actions(self.upper)
        values = list(action)
        if len(values) != grammar.arity:
            raise ActionError(
                f"an action has {grammar.arity} ints {grammar.field_list()}, got {len(values)}: {values}"
            )
        # An integral float or a numpy integer is a bin; anything else is reported as written.
        ints = [int(v) if _is_integer(v) else v for v in values]
        problems = grammar.problems(ints)
        if problems:
            raise ActionError(f"{problems[0].message}; valid: {self.range_text()}")
        return tuple(ints)  # type: ignore[return-value]

    def decode(self, action: Sequence[int]) -> tuple[Vec3, QuatWXYZ, bool]:
        """7 ints -> (position at the voxel centre, normalised quat_wxyz with w >= 0, gripper_open)."""
        a = self.validate(action)
        pos = self.voxel_centers(np.array(a[:3]))
        euler = self.bin_angles(np.array(a[3:6]))
        xyzw = Rotation.from_euler(EULER_SEQ, euler, degrees=True).as_quat()
        quat = normalize_quat_wxyz(quat_xyzw_to_wxyz(xyzw))
        return tuple(float(x) for x in pos), quat, bool(a[6])  # type: ignore[return-value]

    def reencode(self, action: Action) -> DiscreteAction:
        """The 7 ints of a stored action's continuous pose under this codec (a library encoded
        with one rotation rounding serves a codec with the other)."""
        return self.encode(action.position, action.quat_wxyz, action.gripper_open)

    def decode_action(self, action: Sequence[int]) -> Action:
        position, quat, grip = self.decode(action)
        return Action(position=position, quat_wxyz=quat, gripper_open=grip, discrete=self.validate(action))
