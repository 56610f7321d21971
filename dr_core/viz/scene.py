"""A live viser view of a MuJoCo scene, plus the overlays a rollout needs.

Scene tree (viser names are hierarchical, a child moves with its parent):

    /world/<body>/<geom>      every visible geom, posed by its body every update
    /predicted/<i>            predicted waypoints as coordinate frames
    /executed/path            the executed end-effector path
    /demos/<demo id>/path     the retrieved demos' end-effector paths (optional)

Body poses are sent together in ``server.atomic()`` so the browser never shows half an update.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from dr_core.viz import meshes

# MuJoCo geom type ids (mjtGeom).
_PLANE, _SPHERE, _CAPSULE, _ELLIPSOID, _CYLINDER, _BOX, _MESH = 0, 2, 3, 4, 5, 6, 7
_DEMO_COLORS = [(66, 135, 245), (245, 166, 35), (126, 211, 33), (189, 16, 224), (80, 227, 194)]


# The suite's work area (robot base at the origin, the table in +x): what a view shows first.
WORKSPACE_LO, WORKSPACE_HI = (-0.1, -0.45, 0.0), (0.8, 0.45, 0.5)
VIEW_DIRECTION = (1.0, -0.8, 0.75)  # from the table's front-right, above
VIEW_FOV_DEG = 45.0


def _project(points: np.ndarray, pos: np.ndarray, look: np.ndarray, t: float, aspect: float):
    """Normalised image coordinates (u, v in -1..1 when in view) and the camera's right/up axes."""
    fwd = (look - pos) / np.linalg.norm(look - pos)
    right = np.cross(fwd, (0.0, 0.0, 1.0))
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    rel = points - pos
    depth = rel @ fwd
    return rel @ right / depth / (t * aspect), rel @ up / depth / t, right, up


def camera_for_box(
    lo: Sequence[float],
    hi: Sequence[float],
    fov_deg: float = VIEW_FOV_DEG,
    aspect: float = 2.2,
    fill: float = 0.95,
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(position, look_at) of a camera on ``VIEW_DIRECTION`` (vertical field of view
    ``fov_deg``, the Rollout tab's wide ``aspect``) whose image the box ``lo``..``hi`` fills to
    ``fill`` in its tighter direction, centred; found by a few fixed-point steps, since
    perspective makes the near corners loom larger than a bounding sphere would say."""
    lo_, hi_ = np.asarray(lo, float), np.asarray(hi, float)
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    corners = np.where(corners > 0, hi_, lo_)
    d = np.asarray(VIEW_DIRECTION, float)
    d /= np.linalg.norm(d)
    t = float(np.tan(np.radians(fov_deg) / 2))
    look = (lo_ + hi_) / 2
    dist = float(np.linalg.norm(hi_ - lo_)) / t
    for _ in range(40):
        u, v, right, up = _project(corners, look + d * dist, look, t, aspect)
        # Re-centre on the box's image, then scale the distance to the wanted fill.
        look = (
            look
            + right * (u.max() + u.min()) / 2 * t * aspect * dist
            + up * (v.max() + v.min()) / 2 * t * dist
        )
        span = max(u.max() - u.min(), v.max() - v.min()) / 2 / fill
        dist *= float(np.clip(span, 0.8, 1.25)) ** 0.7
    pos = look + d * dist
    return tuple(float(x) for x in pos), tuple(float(x) for x in look)


def frame_camera(server: Any, lo: Sequence[float], hi: Sequence[float], clients: bool = False) -> None:
    """Set the view's initial (and "reset view") camera to frame the box ``lo``..``hi``;
    ``clients``: move the open browsers' cameras there too (a new run starts framed)."""
    pos, look = camera_for_box(lo, hi)
    cam = getattr(server, "initial_camera", None)
    if cam is None:  # older viser
        return
    cam.fov = float(np.radians(VIEW_FOV_DEG))
    cam.position = pos
    cam.look_at = look
    for client in server.get_clients().values() if clients else ():
        try:
            client.camera.fov = float(np.radians(VIEW_FOV_DEG))
            client.camera.position = pos  # moves look_at along: set it after
            client.camera.look_at = look
        except AssertionError:  # the browser has not reported its camera yet: it starts framed
            pass


def _geom_mesh(model: Any, g: int) -> meshes.Mesh | None:
    t, size = int(model.geom_type[g]), model.geom_size[g]
    if t == _BOX:
        return meshes.box(size)
    if t == _SPHERE:
        return meshes.sphere(float(size[0]))
    if t == _ELLIPSOID:
        v, f = meshes.sphere(1.0)
        return (v * size[None, :]).astype(np.float32), f
    if t == _CYLINDER:
        return meshes.cylinder(float(size[0]), float(size[1]))
    if t == _CAPSULE:
        return meshes.capsule(float(size[0]), float(size[1]))
    if t == _PLANE:
        hx = float(size[0]) if size[0] > 0 else 1.0
        hy = float(size[1]) if size[1] > 0 else 1.0
        return meshes.box(np.array([hx, hy, 0.001]))
    if t == _MESH:
        m = int(model.geom_dataid[g])
        va, vn = int(model.mesh_vertadr[m]), int(model.mesh_vertnum[m])
        fa, fn = int(model.mesh_faceadr[m]), int(model.mesh_facenum[m])
        return (
            model.mesh_vert[va : va + vn].astype(np.float32),
            model.mesh_face[fa : fa + fn].astype(np.uint32),
        )
    return None  # height fields and SDFs are not drawn


def _rgb(model: Any, g: int) -> tuple[tuple[int, int, int], float]:
    rgba = model.geom_rgba[g]
    mat = int(model.geom_matid[g])
    if mat >= 0 and np.allclose(rgba, [0.5, 0.5, 0.5, 1.0]):  # MuJoCo's default: use the material's
        rgba = model.mat_rgba[mat]
    rgb = tuple(int(round(255 * float(c))) for c in rgba[:3])
    return rgb, float(rgba[3])  # type: ignore[return-value]


class MujocoViserScene:
    """Mirror a MuJoCo model into a viser server and update it from ``MjData``.

    Args:
        server: a ``viser.ViserServer``.
        model: the ``mujoco.MjModel`` to draw.
        max_geom_group: geoms in a higher group (MuJoCo's collision-only groups) are skipped.
        pose: where the bodies are drawn first: anything with ``xpos`` and ``xquat`` (wxyz),
            e.g. the ``MjData`` after a reset. Without it every body starts at the origin
            until the first :meth:`update`, which shows the arm folded into its base.
    """

    def __init__(self, server: Any, model: Any, max_geom_group: int = 2, pose: Any = None):
        import mujoco

        self.server = server
        self.model = model
        self._bodies: dict[int, Any] = {}
        self._overlays: list[Any] = []
        self._paths: dict[str, Any] = {}
        names = [
            mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or f"body{b}" for b in range(model.nbody)
        ]
        self.body_names = [n.replace("/", "_") for n in names]
        scene = server.scene
        for g in range(model.ngeom):
            if int(model.geom_group[g]) > max_geom_group:
                continue
            rgb, alpha = _rgb(model, g)
            if alpha <= 0.0:
                continue
            mesh = _geom_mesh(model, g)
            if mesh is None:
                continue
            b = int(model.geom_bodyid[g])
            if b not in self._bodies:
                at = {}
                if pose is not None:
                    at = {
                        "position": tuple(float(x) for x in pose.xpos[b]),
                        "wxyz": tuple(float(x) for x in pose.xquat[b]),
                    }
                self._bodies[b] = scene.add_frame(f"/world/{self.body_names[b]}", show_axes=False, **at)
            scene.add_mesh_simple(
                f"/world/{self.body_names[b]}/geom{g}",
                vertices=mesh[0],
                faces=mesh[1],
                color=rgb,
                opacity=None if alpha >= 1.0 else alpha,
                side="double",
                position=tuple(float(x) for x in model.geom_pos[g]),
                wxyz=tuple(float(x) for x in model.geom_quat[g]),
                cast_shadow=False,
                receive_shadow=False,
            )

    @property
    def num_bodies(self) -> int:
        return len(self._bodies)

    def body_poses(self) -> dict[str, tuple[tuple[float, ...], tuple[float, ...]]]:
        """Every drawn body's pose as last sent to the browsers: name -> (position, wxyz)."""
        return {
            self.body_names[b]: (tuple(float(x) for x in h.position), tuple(float(x) for x in h.wxyz))
            for b, h in self._bodies.items()
        }

    def update(self, data: Any) -> None:
        """Move every drawn body to its pose in ``data`` (one atomic update)."""
        self.update_poses(data.xpos, data.xquat)

    def update_poses(self, xpos: np.ndarray, xquat: np.ndarray) -> None:
        """Move every drawn body to ``xpos[b]``, ``xquat[b]`` (wxyz), e.g. a recorded frame."""
        with self.server.atomic():
            for b, handle in self._bodies.items():
                handle.position = tuple(float(x) for x in xpos[b])
                handle.wxyz = tuple(float(x) for x in xquat[b])

    def frame(self, data: Any, pad: float = 0.12) -> None:
        """Aim the view's initial camera at the box around every body (the robot and the objects)."""
        xpos = np.asarray(data.xpos)[1:]
        lo, hi = xpos.min(axis=0) - pad, xpos.max(axis=0) + pad
        lo[2] = max(0.0, lo[2] - pad)  # the table top is z = 0: no need to look below it
        frame_camera(self.server, lo, hi, clients=True)

    # -- rollout overlays --------------------------------------------------------------------
    def show_waypoints(
        self, poses: Sequence[tuple[Sequence[float], Sequence[float]]], prefix: str = "/predicted"
    ) -> None:
        """Predicted end-effector targets (position, quat_wxyz) as small coordinate frames."""
        for h in self._overlays:
            if h.name.startswith(prefix):
                h.remove()
        self._overlays = [h for h in self._overlays if not h.name.startswith(prefix)]
        for i, (p, q) in enumerate(poses):
            self._overlays.append(
                self.server.scene.add_frame(
                    f"{prefix}/{i}",
                    axes_length=0.05,
                    axes_radius=0.004,
                    position=tuple(float(x) for x in p),
                    wxyz=tuple(float(x) for x in q),
                )
            )

    def show_path(
        self,
        points: Sequence[Sequence[float]],
        name: str = "/executed/path",
        color: tuple[int, int, int] = (230, 60, 60),
    ) -> Any:
        """A polyline through ``points``, replacing any earlier one of that name (fewer than
        two points: none)."""
        pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
        old = self._paths.pop(name, None)
        if len(pts) < 2:
            if old is not None:
                old.remove()
            return None
        segments = np.stack([pts[:-1], pts[1:]], axis=1)
        self._paths[name] = self.server.scene.add_line_segments(
            name, points=segments, colors=color, thickness=0.004
        )
        return self._paths[name]

    def show_demo_paths(self, paths: dict[str, Sequence[Sequence[float]]]) -> None:
        """The retrieved demos' end-effector paths, one colour each."""
        for i, (demo_id, pts) in enumerate(paths.items()):
            safe = demo_id.replace("/", "_")
            self.show_path(pts, name=f"/demos/{safe}/path", color=_DEMO_COLORS[i % len(_DEMO_COLORS)])

    def clear_overlays(self) -> None:
        for h in self._overlays:
            h.remove()
        self._overlays = []
