"""RGB-D cameras and object positions for real rollouts.

Built here: a camera :class:`RGBDCamera` protocol, :class:`RealSenseCamera` (pyrealsense2, imported
lazily), :class:`StaticCamera` (fixed frames, for tests and replays), and two ways to name object
positions: a user-supplied detector callable (:class:`DetectorLocator`) and manual points
(:class:`ManualPoints`: pixels clicked in a dashboard, or measured coordinates). No learned
detector ships with dr_core.

Frames use the standard pinhole model (positive focal lengths, u = column, v = row) and carry
their camera -> robot-base transform, so positions come out in the robot base frame in metres.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from dr_core.data.records import ObjectState, Vec3
from dr_core.decompose.importers.rlbench_images import pixels_to_world
from dr_core.robots.exceptions import CameraError, RobotBackendNotInstalledError


@dataclass(frozen=True, kw_only=True)
class RGBDFrame:
    """One aligned RGB-D frame: rgb (H, W, 3) uint8, depth (H, W) metres (0 = no reading)."""

    rgb: np.ndarray
    depth_m: np.ndarray
    intrinsics: np.ndarray  # 3x3 K
    camera_to_base: np.ndarray = field(default_factory=lambda: np.eye(4))  # 4x4
    timestamp: float = 0.0

    def __post_init__(self) -> None:
        if np.asarray(self.rgb).shape[:2] != np.asarray(self.depth_m).shape:
            raise CameraError(f"rgb {np.shape(self.rgb)} and depth {np.shape(self.depth_m)} are not aligned")
        if np.asarray(self.intrinsics).shape != (3, 3) or np.asarray(self.camera_to_base).shape != (4, 4):
            raise CameraError("intrinsics must be 3x3 and camera_to_base 4x4")

    def deproject(self, u: float, v: float, window: int = 2) -> Vec3:
        """The base-frame point (metres) at pixel (u, v): the median valid depth in a small window
        (depth cameras have holes), back-projected through K and the camera pose."""
        h, w = self.depth_m.shape
        ui, vi = int(round(u)), int(round(v))
        if not (0 <= ui < w and 0 <= vi < h):
            raise CameraError(f"pixel ({u}, {v}) is outside the {w}x{h} image")
        patch = self.depth_m[max(vi - window, 0) : vi + window + 1, max(ui - window, 0) : ui + window + 1]
        valid = patch[np.isfinite(patch) & (patch > 0)]
        if valid.size == 0:
            raise CameraError(f"no depth reading near pixel ({ui}, {vi}); click a textured surface")
        depth = np.zeros_like(self.depth_m, dtype=float)
        depth[vi, ui] = float(np.median(valid))
        mask = np.zeros(depth.shape, dtype=bool)
        mask[vi, ui] = True
        p = pixels_to_world(depth, self.intrinsics, self.camera_to_base, mask)[0]
        return tuple(float(x) for x in p)  # type: ignore[return-value]

    def mask_position(self, mask: np.ndarray, min_pixels: int = 20) -> Vec3:
        """The mean base-frame point of a boolean mask's pixels with valid depth."""
        m = np.asarray(mask, dtype=bool) & np.isfinite(self.depth_m) & (self.depth_m > 0)
        if m.sum() < min_pixels:
            raise CameraError(f"the mask has {int(m.sum())} pixels with depth, fewer than {min_pixels}")
        pts = pixels_to_world(self.depth_m, self.intrinsics, self.camera_to_base, m)
        return tuple(float(x) for x in pts.mean(axis=0))  # type: ignore[return-value]


@runtime_checkable
class RGBDCamera(Protocol):
    """An RGB-D camera: ``start()``, ``read() -> RGBDFrame``, ``stop()``."""

    name: str

    def start(self) -> None: ...

    def read(self) -> RGBDFrame: ...

    def stop(self) -> None: ...


class StaticCamera:
    """Serves given frames in turn (the last one repeats): tests, replays, a saved snapshot."""

    def __init__(self, frames: Sequence[RGBDFrame], name: str = "front"):
        if not frames:
            raise CameraError("StaticCamera needs at least one frame")
        self.name = name
        self._frames = list(frames)
        self._i = 0

    def start(self) -> None:
        self._i = 0

    def read(self) -> RGBDFrame:
        frame = self._frames[min(self._i, len(self._frames) - 1)]
        self._i += 1
        return frame

    def stop(self) -> None:
        pass


class RealSenseCamera:
    """An Intel RealSense (D415/D435/...) through pyrealsense2, depth aligned to colour.

    Args:
        camera_to_base: the camera pose in the robot base frame (from a hand-eye calibration).
        serial: pick one device when several are plugged in.
    """

    def __init__(
        self,
        camera_to_base: np.ndarray,
        *,
        width: int = 640,
        height: int = 480,
        fps: int = 30,
        serial: str | None = None,
        name: str = "front",
    ):
        self.name = name
        self.camera_to_base = np.asarray(camera_to_base, dtype=float)
        if self.camera_to_base.shape != (4, 4):
            raise CameraError("camera_to_base must be a 4x4 transform (camera pose in the robot base frame)")
        self.width, self.height, self.fps, self.serial = width, height, fps, serial
        self._pipeline: Any = None

    @staticmethod
    def _sdk() -> Any:
        try:
            import pyrealsense2 as rs
        except ImportError as e:
            raise RobotBackendNotInstalledError(
                f"RealSense support needs pyrealsense2: pip install pyrealsense2 ({e})"
            ) from None
        return rs

    def start(self) -> None:
        rs = self._sdk()
        cfg = rs.config()
        if self.serial:
            cfg.enable_device(self.serial)
        cfg.enable_stream(rs.stream.color, self.width, self.height, rs.format.rgb8, self.fps)
        cfg.enable_stream(rs.stream.depth, self.width, self.height, rs.format.z16, self.fps)
        self._pipeline = rs.pipeline()
        try:
            profile = self._pipeline.start(cfg)
        except RuntimeError as e:
            self._pipeline = None
            raise CameraError(f"cannot start the RealSense ({e}); is it plugged into USB 3?") from None
        self._depth_scale = profile.get_device().first_depth_sensor().get_depth_scale()
        self._align = rs.align(rs.stream.color)
        intr = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        self._k = np.array([[intr.fx, 0.0, intr.ppx], [0.0, intr.fy, intr.ppy], [0.0, 0.0, 1.0]])

    def read(self) -> RGBDFrame:
        if self._pipeline is None:
            raise CameraError("the RealSense is not started; call start()")
        frames = self._align.process(self._pipeline.wait_for_frames())
        color, depth = frames.get_color_frame(), frames.get_depth_frame()
        if not color or not depth:
            raise CameraError("the RealSense returned an incomplete frame")
        return RGBDFrame(
            rgb=np.asanyarray(color.get_data()).copy(),
            depth_m=np.asanyarray(depth.get_data()).astype(np.float32) * self._depth_scale,
            intrinsics=self._k,
            camera_to_base=self.camera_to_base,
            timestamp=time.time(),
        )

    def stop(self) -> None:
        if self._pipeline is not None:
            self._pipeline.stop()
            self._pipeline = None


# A detector maps an RGB image to {object name: boolean mask (H, W) or (u, v) pixel}.
Detector = Callable[[np.ndarray], Mapping[str, Any]]


class DetectorLocator:
    """Object positions from a user-supplied detector (masks or pixels) plus the frame's depth."""

    def __init__(self, detector: Detector, min_pixels: int = 20):
        self.detector = detector
        self.min_pixels = min_pixels

    def __call__(self, frame: RGBDFrame) -> dict[str, ObjectState]:
        out = {}
        for name, det in self.detector(frame.rgb).items():
            arr = np.asarray(det)
            if arr.shape == frame.depth_m.shape:
                pos = frame.mask_position(arr.astype(bool), self.min_pixels)
            elif arr.shape == (2,):
                pos = frame.deproject(float(arr[0]), float(arr[1]))
            else:
                raise CameraError(
                    f"detector output for {name!r} must be a mask of shape {frame.depth_m.shape} "
                    "or a (u, v) pixel, "
                    f"got shape {arr.shape}"
                )
            out[name] = ObjectState(position=pos)
        return out


class ManualPoints:
    """Object positions set by hand: a pixel clicked in a dashboard, or a measured point (metres)."""

    def __init__(self) -> None:
        self._pixels: dict[str, tuple[float, float]] = {}
        self._points: dict[str, Vec3] = {}

    def set_pixel(self, name: str, u: float, v: float) -> None:
        self._points.pop(name, None)
        self._pixels[name] = (float(u), float(v))

    def set_point(self, name: str, position: Sequence[float]) -> None:
        self._pixels.pop(name, None)
        self._points[name] = ObjectState(position=tuple(position)).position  # type: ignore[arg-type]

    def remove(self, name: str) -> None:
        self._pixels.pop(name, None)
        self._points.pop(name, None)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(sorted({*self._pixels, *self._points}))

    def __call__(self, frame: RGBDFrame | None = None) -> dict[str, ObjectState]:
        out = {n: ObjectState(position=p) for n, p in self._points.items()}
        if self._pixels and frame is None:
            raise CameraError(
                f"objects {sorted(self._pixels)} were clicked as pixels; a camera frame is needed"
            )
        for n, (u, v) in self._pixels.items():
            out[n] = ObjectState(position=frame.deproject(u, v))  # type: ignore[union-attr]
        return dict(sorted(out.items()))
