"""RLBench image conventions: packed depth, handle-coded masks, and pixels -> world points.

- Depth PNGs pack a normalised depth d in [0, 1] as a 24-bit integer with R the high byte:
  ``d = (65536 R + 256 G + B) / (2**24 - 1)``; metres are ``near + d * (far - near)`` with
  ``near``/``far`` from ``misc['<cam>_camera_near']`` / ``['<cam>_camera_far']``.
- Mask PNGs code a CoppeliaSim object handle per pixel with R the *low* byte:
  ``id = R + 256 G + 65536 B`` (note: the opposite byte order of depth). RLBench's own loader
  multiplies the PNG bytes by 255 once more; the ids here are the true handles, as PyRep's
  ``Object.get_object_name(handle)`` knows them.
- ``misc['<cam>_camera_intrinsics']`` is the 3x3 K of PyRep (its focal lengths are negative) and
  ``misc['<cam>_camera_extrinsics']`` the 4x4 camera pose in the world (camera -> world). A pixel
  at column u, row v with depth z is at ``R K^-1 [u z, v z, z] + t`` in the world.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from dr_core.decompose.importers.exceptions import RLBenchImportError

DEPTH_SCALE = 2**24 - 1  # RLBench's const.DEPTH_SCALE


def decode_depth_png(rgb: np.ndarray, near: float | None = None, far: float | None = None) -> np.ndarray:
    """A depth PNG's (H, W, 3) uint8 pixels -> (H, W) float depth; metres when near/far are given."""
    a = np.asarray(rgb)
    if a.ndim != 3 or a.shape[2] < 3:
        raise RLBenchImportError(f"a depth image must be 24-bit RGB (H, W, 3), got shape {a.shape}")
    a = a[..., :3].astype(np.int64)
    d = (a[..., 0] * 65536 + a[..., 1] * 256 + a[..., 2]) / DEPTH_SCALE
    if near is None or far is None:
        return d
    return float(near) + d * (float(far) - float(near))


def encode_depth_png(depth: np.ndarray, near: float | None = None, far: float | None = None) -> np.ndarray:
    """Inverse of :func:`decode_depth_png` (used to write fixtures)."""
    d = np.asarray(depth, dtype=float)
    if near is not None and far is not None:
        d = (d - near) / (far - near)
    v = np.clip(np.floor(d * DEPTH_SCALE + 0.5), 0, DEPTH_SCALE).astype(np.int64)
    return np.stack([(v >> 16) & 255, (v >> 8) & 255, v & 255], axis=-1).astype(np.uint8)


def decode_mask_png(rgb: np.ndarray) -> np.ndarray:
    """A mask PNG's (H, W, 3) uint8 pixels -> (H, W) int64 object handles (R + 256 G + 65536 B)."""
    a = np.asarray(rgb)
    if a.ndim == 2:  # already one channel (masks_as_one_channel)
        return a.astype(np.int64)
    if a.ndim != 3 or a.shape[2] < 3:
        raise RLBenchImportError(f"a mask image must be RGB (H, W, 3), got shape {a.shape}")
    a = a[..., :3].astype(np.int64)
    return a[..., 0] + a[..., 1] * 256 + a[..., 2] * 65536


def encode_mask_png(ids: np.ndarray) -> np.ndarray:
    """Inverse of :func:`decode_mask_png` (used to write fixtures)."""
    v = np.asarray(ids, dtype=np.int64)
    return np.stack([v & 255, (v >> 8) & 255, (v >> 16) & 255], axis=-1).astype(np.uint8)


def pixels_to_world(
    depth_m: np.ndarray, intrinsics: np.ndarray, extrinsics: np.ndarray, where: np.ndarray | None = None
) -> np.ndarray:
    """World points (N, 3) of the pixels selected by ``where`` (all pixels if None)."""
    k = np.asarray(intrinsics, dtype=float)
    t = np.asarray(extrinsics, dtype=float)
    if k.shape != (3, 3) or t.shape != (4, 4):
        raise RLBenchImportError(
            f"camera intrinsics must be 3x3 and extrinsics 4x4, got {k.shape} and {t.shape}"
        )
    d = np.asarray(depth_m, dtype=float)
    rows, cols = np.nonzero(where) if where is not None else np.indices(d.shape).reshape(2, -1)
    z = d[rows, cols]
    pix = np.stack([cols * z, rows * z, z], axis=0)  # u = column, v = row (PyRep's convention)
    cam = np.linalg.solve(k, pix)
    return (t[:3, :3] @ cam).T + t[:3, 3]


def world_to_pixels(points: np.ndarray, intrinsics: np.ndarray, extrinsics: np.ndarray) -> np.ndarray:
    """Project world points (N, 3) -> (N, 3) rows of (u, v, depth) (used to write fixtures)."""
    k = np.asarray(intrinsics, dtype=float)
    t = np.asarray(extrinsics, dtype=float)
    cam = (np.asarray(points, dtype=float) - t[:3, 3]) @ t[:3, :3]  # R^T (p - c)
    uvw = cam @ k.T
    return np.stack([uvw[:, 0] / uvw[:, 2], uvw[:, 1] / uvw[:, 2], cam[:, 2]], axis=1)


def object_points(
    views: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
    names: Mapping[int, str],
    min_pixels: int = 1,
) -> dict[str, np.ndarray]:
    """Each named object's world points, pooled over the cameras.

    Args:
        views: per camera ``(depth_m, mask_ids, intrinsics, extrinsics)``.
        names: mask id -> object name; ids not in it are ignored. Several ids may share a name
            (an object made of several shapes).
        min_pixels: a camera contributes an object only if it sees at least this many pixels.
    """
    pooled: dict[str, list[np.ndarray]] = {}
    for depth, ids, k, t in views:
        ids = np.asarray(ids)
        if ids.shape != np.asarray(depth).shape:
            raise RLBenchImportError(f"mask shape {ids.shape} differs from depth shape {np.shape(depth)}")
        present, counts = np.unique(ids, return_counts=True)
        for oid, count in zip(present.tolist(), counts.tolist(), strict=True):
            name = names.get(int(oid))
            if name is None or count < min_pixels:
                continue
            pooled.setdefault(name, []).append(pixels_to_world(depth, k, t, ids == oid))
    return {n: np.concatenate(p, axis=0) for n, p in pooled.items()}


def object_positions(
    views: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
    names: Mapping[int, str],
    min_pixels: int = 1,
) -> dict[str, tuple[float, float, float]]:
    """The mean world point of each named object over the cameras (as X-ICM / RoboPrompt do)."""
    pts = object_points(views, names, min_pixels)
    return {n: tuple(float(v) for v in p.mean(axis=0)) for n, p in sorted(pts.items())}  # type: ignore[misc]
