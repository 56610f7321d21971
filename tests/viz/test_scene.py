"""The viser mirror of a real MuJoCo model, on a real viser server bound to 127.0.0.1."""

from __future__ import annotations

import socket

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")
viser = pytest.importorskip("viser")

from dr_core.viz import MujocoViserScene, meshes  # noqa: E402

XML = """
<mujoco>
  <worldbody>
    <geom type="plane" size="1 1 0.1" rgba="0.9 0.9 0.9 1"/>
    <body name="arm" pos="0 0 0.5">
      <joint type="hinge" axis="0 0 1"/>
      <geom type="capsule" size="0.02 0.1" rgba="1 0 0 1"/>
      <body name="hand" pos="0.2 0 0">
        <geom type="box" size="0.02 0.03 0.04"/>
        <geom type="cylinder" size="0.01 0.05" rgba="0 1 0 1"/>
        <geom type="ellipsoid" size="0.01 0.02 0.03" rgba="0 0 1 0.5"/>
        <geom type="sphere" size="0.01" group="3"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def server():
    srv = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    yield srv
    srv.stop()


def test_mirror_and_update(server):
    model = mujoco.MjModel.from_xml_string(XML)
    data = mujoco.MjData(model)
    scene = MujocoViserScene(server, model)
    assert scene.num_bodies == 3  # world (the plane), arm, hand; the group-3 sphere is skipped
    data.qpos[0] = np.pi / 2
    mujoco.mj_forward(model, data)
    scene.update(data)
    hand = scene._bodies[model.body("hand").id]
    assert np.allclose(hand.position, [0.0, 0.2, 0.5], atol=1e-6)
    scene.show_waypoints([((0.1, 0, 0.6), (1, 0, 0, 0)), ((0.2, 0, 0.6), (1, 0, 0, 0))])
    assert len(scene._overlays) == 2
    scene.show_waypoints([((0.1, 0, 0.6), (1, 0, 0, 0))])
    assert len(scene._overlays) == 1
    assert scene.show_path([(0, 0, 0.5), (0.1, 0, 0.6), (0.2, 0, 0.6)]) is not None
    assert scene.show_path([(0, 0, 0.5)]) is None
    scene.show_demo_paths({"demo/1": [(0, 0, 0.5), (0.1, 0.1, 0.5)]})
    scene.clear_overlays()


@pytest.mark.parametrize(
    "mesh",
    [
        meshes.box(np.array([0.1, 0.2, 0.3])),
        meshes.sphere(0.5),
        meshes.cylinder(0.1, 0.2),
        meshes.capsule(0.1, 0.2),
    ],
)
def test_primitive_meshes_are_valid(mesh):
    v, f = mesh
    assert v.dtype == np.float32 and f.dtype == np.uint32
    assert f.max() < len(v) and len(f) > 0


def test_capsule_extent():
    v, _ = meshes.capsule(0.1, 0.2)
    assert v[:, 2].min() == pytest.approx(-0.3) and v[:, 2].max() == pytest.approx(0.3)
    assert np.linalg.norm(v[:, :2], axis=1).max() == pytest.approx(0.1)


def test_the_view_is_framed_on_the_workspace(server):
    """The initial camera looks at the work area's centre from close enough that the box fills
    most of a wide view (the issue: the scene filled about a quarter of the frame)."""
    from dr_core.viz.scene import VIEW_FOV_DEG, WORKSPACE_HI, WORKSPACE_LO, camera_for_box, frame_camera

    frame_camera(server, WORKSPACE_LO, WORKSPACE_HI)
    pos, look = np.asarray(server.initial_camera.position), np.asarray(server.initial_camera.look_at)
    assert server.initial_camera.fov == pytest.approx(np.radians(VIEW_FOV_DEG))
    # Project the box's corners with that camera (the tab's wide view: aspect 2.2).
    from dr_core.viz.scene import _project

    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    corners = np.where(corners > 0, WORKSPACE_HI, WORKSPACE_LO)
    u, v, _, _ = _project(corners, pos, look, np.tan(np.radians(VIEW_FOV_DEG) / 2), 2.2)
    assert np.all(np.abs(u) <= 1.0) and np.all(np.abs(v) <= 1.0)  # all of the work area in view...
    assert v.max() - v.min() >= 1.8 and u.max() - u.min() >= 1.0  # ...filling the frame's height
    assert camera_for_box(WORKSPACE_LO, WORKSPACE_HI) == (tuple(pos), tuple(look))


def test_the_bodies_are_drawn_at_the_given_pose_from_the_start(server):
    """Given the reset's MjData, every body is sent posed; without it the arm would sit folded
    into the origin until the first update (the floating gripper of a fresh run)."""
    model = mujoco.MjModel.from_xml_string(XML)
    data = mujoco.MjData(model)
    data.qpos[0] = np.pi / 2
    mujoco.mj_forward(model, data)
    scene = MujocoViserScene(server, model, pose=data)
    poses = scene.body_poses()
    assert np.allclose(poses["hand"][0], [0.0, 0.2, 0.5], atol=1e-6)
    assert np.allclose(poses["arm"][1], data.xquat[model.body("arm").id], atol=1e-6)
    assert np.allclose(MujocoViserScene(server, model).body_poses()["hand"][0], 0.0)  # the old start
