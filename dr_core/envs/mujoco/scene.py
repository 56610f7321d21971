"""The tabletop scene: the Franka Panda of the gymnasium-robotics wheel, a table, cameras and a
task's objects, compiled with MjSpec; and :class:`Sim`, named access to its state.

The Panda's MJCF files are read from the installed wheel (found with importlib), never copied.
The robot gets gravity compensation (``gravcomp=1`` on its bodies) so its position actuators
hold poses without sag; shadows and reflections are off for fast, stable headless rendering.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Sequence
from functools import lru_cache
from pathlib import Path

import mujoco
import numpy as np

from dr_core.envs.exceptions import SceneError
from dr_core.envs.mujoco.objects import ObjectSpec

ARM_JOINTS = tuple(f"robot:panda0_joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("robot:panda0_finger_joint1", "robot:panda0_finger_joint2")
EE_SITE = "end_effector"
FINGER_OPEN = 0.04  # metres of travel per finger
# RLBench's five cameras. front and overhead frame the whole workspace (every object of every
# task); the shoulders look over the robot's base from each side; wrist rides on the hand.
CAMERAS = ("front", "wrist", "overhead", "left_shoulder", "right_shoulder")
CAMERA_LOOK_AT: dict[str, tuple[tuple[float, float, float], tuple[float, float, float], float]] = {
    "front": ((1.12, 0.0, 0.62), (0.48, 0.0, 0.07), 45.0),
    "left_shoulder": ((0.08, 0.52, 0.68), (0.5, -0.02, 0.05), 50.0),
    "right_shoulder": ((0.08, -0.52, 0.68), (0.5, 0.02, 0.05), 50.0),
}
ARM_DAMPING = (40.0, 40.0, 40.0, 40.0, 6.0, 6.0, 6.0)  # N m s/rad (see build_model)
# A comfortable top-down configuration; the env's home pose is solved from it.
HOME_SEED = (0.0, -0.4, 0.0, -2.45, 0.0, 0.5, 0.0)


@lru_cache(maxsize=1)
def franka_assets_dir() -> Path:
    """The ``franka_assets`` folder inside the installed gymnasium-robotics wheel."""
    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or not spec.submodule_search_locations:
        raise SceneError(
            "the Panda model comes from the gymnasium-robotics wheel, which is not installed; "
            "install the sim extra: pip install 'decompose-recompose[sim]'"
        )
    root = Path(next(iter(spec.submodule_search_locations)))
    path = root / "envs" / "assets" / "kitchen_franka" / "franka_assets"
    missing = [f for f in ("assets.xml", "chain.xml", "actuator.xml") if not (path / f).is_file()]
    if missing:
        raise SceneError(f"gymnasium-robotics at {root} lacks the Franka assets {missing} in {path}")
    return path


def look_at_xyaxes(pos: Sequence[float], target: Sequence[float]) -> str:
    """MJCF ``xyaxes`` of a camera at ``pos`` looking at ``target`` with world z up."""
    f = np.asarray(target, float) - np.asarray(pos, float)
    f /= np.linalg.norm(f)
    x = np.cross(f, (0.0, 0.0, 1.0))
    x /= np.linalg.norm(x)
    y = np.cross(-f, x)
    return " ".join(f"{v:.4f}" for v in (*x, *y))


def _camera_xml() -> str:
    out = [
        f'<camera name="{name}" pos="{p[0]} {p[1]} {p[2]}" xyaxes="{look_at_xyaxes(p, t)}" fovy="{fovy}"/>'
        for name, (p, t, fovy) in CAMERA_LOOK_AT.items()
    ]
    # Straight down over the workspace's centre, image up = +x (away from the robot).
    out.append('<camera name="overhead" pos="0.5 0 1.5" xyaxes="0 -1 0 1 0 0" fovy="31"/>')
    return "\n    ".join(out)


def _robot_xml(with_table: bool, objects: Sequence[ObjectSpec]) -> str:
    p = franka_assets_dir()
    bodies = "\n".join(o.xml for o in objects if o.xml)
    excludes = "\n".join(f'<exclude body1="{a}" body2="{b}"/>' for o in objects for a, b in o.excludes)
    table = (
        '<geom name="table" type="box" size="0.55 0.7 0.02" pos="0.4 0 -0.02" rgba="0.82 0.78 0.7 '
        '1" friction="0.3 0.005 0.0001"/>'
        '<geom name="floor" type="plane" size="3 3 0.1" pos="0 0 -0.75" rgba="0.35 0.35 0.38 1"/>'
        if with_table
        else ""
    )
    return f"""<mujoco model="dr_tabletop">
  <include file="{p / "assets.xml"}"/>
  <compiler angle="radian" meshdir="{p / "meshes"}" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="5"/>
  <visual><quality shadowsize="0"/><global offwidth="640" offheight="640"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.6 0.6 0.6" specular="0 0 0"/></visual>
  <include file="{p / "actuator.xml"}"/>
  <worldbody>
    <light name="top" pos="0.4 0 1.6" dir="0 0 -1" diffuse="0.5 0.5 0.5" specular="0 0 0" castshadow="false"/>
    {table}
    {_camera_xml()}
    <body name="robot_base" pos="0 0 0"><include file="{p / "chain.xml"}"/></body>
    {bodies}
  </worldbody>
  <contact>{excludes}</contact>
</mujoco>"""


def build_model(objects: Sequence[ObjectSpec], with_table: bool = True) -> mujoco.MjModel:
    """Compile the scene with ``objects`` (robot only, no table, when ``with_table`` is False
    and ``objects`` is empty: the IK model)."""
    names = [o.name for o in objects]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise SceneError(f"object names must be unique in a scene, repeated: {dupes}")
    try:
        spec = mujoco.MjSpec.from_string(_robot_xml(with_table, objects))
    except Exception as e:
        raise SceneError(f"cannot parse the scene MJCF: {e}") from e
    for body in spec.bodies:
        if body.name.startswith("panda0"):
            body.gravcomp = 1.0
    link7 = spec.body("panda0_link7")
    if link7 is None:
        raise SceneError("the Panda chain has no body 'panda0_link7' for the wrist camera")
    # Wrist camera: beside the hand, looking along the fingers (link7 +z).
    link7.add_camera(
        name="wrist", pos=[0.045, -0.045, 0.16], xyaxes=[0.707, 0.707, 0, 0.707, -0.707, 0], fovy=75
    )
    try:
        model = spec.compile()
    except Exception as e:
        raise SceneError(f"cannot compile the scene: {e}") from e
    for mat in range(model.nmat):  # reflections off (the bundled ground material reflects)
        model.mat_reflectance[mat] = 0.0
    # The kitchen model damps the arm joints at 100 N m s/rad; with its 87 N m force limit that
    # caps joint speed near 0.9 rad/s and bends Cartesian paths by centimetres. Damping near
    # critical for the position servos keeps tracking tight.
    for i, joint in enumerate(ARM_JOINTS):
        model.dof_damping[model.joint(joint).dofadr[0]] = ARM_DAMPING[i]
    return model


def mat_to_quat(mat: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(mat, dtype=float).reshape(9))
    return q if q[0] >= 0 else -q


class Sim:
    """A compiled scene with named accessors (body poses, joint values, contacts, the EE)."""

    def __init__(self, model: mujoco.MjModel, objects: Sequence[ObjectSpec] = ()):
        self.model = model
        self.data = mujoco.MjData(model)
        self.objects = {o.name: o for o in objects}
        self.arm_qpos = np.array([model.joint(j).qposadr[0] for j in ARM_JOINTS])
        self.arm_dof = np.array([model.joint(j).dofadr[0] for j in ARM_JOINTS])
        self.finger_qpos = np.array([model.joint(j).qposadr[0] for j in FINGER_JOINTS])
        self.finger_dof = np.array([model.joint(j).dofadr[0] for j in FINGER_JOINTS])
        self.ee_site = model.site(EE_SITE).id
        self.robot_bodies = {b for b in range(model.nbody) if (model.body(b).name or "").startswith("panda0")}
        self.finger_bodies = {model.body("panda0_leftfinger").id, model.body("panda0_rightfinger").id}
        for o in objects:
            self.body_id(o.name)  # fail early on a primitive whose body is misnamed

    # -- names ------------------------------------------------------------------------------
    def body_id(self, name: str) -> int:
        bid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, name)
        if bid < 0:
            raise SceneError(f"no body {name!r} in the scene; objects: {', '.join(self.objects) or 'none'}")
        return bid

    def joint_value(self, joint: str) -> float:
        return float(self.data.qpos[self.model.joint(joint).qposadr[0]])

    def set_joint_value(self, joint: str, value: float) -> None:
        self.data.qpos[self.model.joint(joint).qposadr[0]] = value

    # -- poses ------------------------------------------------------------------------------
    def body_pos(self, name: str) -> np.ndarray:
        return self.data.xpos[self.body_id(name)].copy()

    def body_quat(self, name: str) -> np.ndarray:
        q = self.data.xquat[self.body_id(name)].copy()
        return q if q[0] >= 0 else -q

    def place_fixed(self, name: str, position: Sequence[float], yaw: float = 0.0) -> None:
        """Move a fixed (jointless root) body: writes ``model.body_pos`` / ``body_quat``."""
        bid = self.body_id(name)
        self.model.body_pos[bid] = position
        self.model.body_quat[bid] = (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))

    def place_free(self, name: str, position: Sequence[float], yaw: float = 0.0) -> None:
        adr = self.model.joint(f"{name}_free").qposadr[0]
        self.data.qpos[adr : adr + 3] = position
        self.data.qpos[adr + 3 : adr + 7] = (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))
        dof = self.model.joint(f"{name}_free").dofadr[0]
        self.data.qvel[dof : dof + 6] = 0.0

    def ee_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """End-effector site (position, quat_wxyz with w >= 0)."""
        return self.data.site_xpos[self.ee_site].copy(), mat_to_quat(self.data.site_xmat[self.ee_site])

    def finger_width(self) -> float:
        return float(self.data.qpos[self.finger_qpos].sum())

    # -- contacts ---------------------------------------------------------------------------
    def _root_of(self, body: int, names: set[int]) -> int | None:
        while body > 0:
            if body in names:
                return body
            body = int(self.model.body_parentid[body])
        return None

    def touching_fingers(self, name: str) -> bool:
        """Whether both fingers touch body ``name`` (or its children): it is held."""
        bid = self.body_id(name)
        touched = set()
        for i in range(self.data.ncon):
            c = self.data.contact[i]
            b1, b2 = int(self.model.geom_bodyid[c.geom1]), int(self.model.geom_bodyid[c.geom2])
            for fb, ob in ((b1, b2), (b2, b1)):
                if fb in self.finger_bodies and self._root_of(ob, {bid}) is not None:
                    touched.add(fb)
        return len(touched) == 2

    def contacts_with_robot(self) -> list[tuple[str, str, float]]:
        """(robot body, other body, penetration m) for contacts between the robot and bodies
        that are fixed to the world (table, bin, cabinet...)."""
        out = []
        for i in range(self.data.ncon):
            c = self.data.contact[i]
            b1, b2 = int(self.model.geom_bodyid[c.geom1]), int(self.model.geom_bodyid[c.geom2])
            for rb, ob in ((b1, b2), (b2, b1)):
                if rb in self.robot_bodies and ob not in self.robot_bodies:
                    if int(self.model.body_weldid[ob]) == 0:  # welded to the world: fixed
                        geom = c.geom2 if ob == b2 else c.geom1
                        name = self.model.geom(geom).name if ob == 0 else self.model.body(ob).name
                        out.append((self.model.body(rb).name, name or "world", float(-c.dist)))
        return out

    # -- state ------------------------------------------------------------------------------
    def forward(self) -> None:
        mujoco.mj_forward(self.model, self.data)

    def get_physics_state(self) -> np.ndarray:
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        state = np.empty(mujoco.mj_stateSize(self.model, spec))
        mujoco.mj_getState(self.model, self.data, state, spec)
        return state

    def set_physics_state(self, state: np.ndarray) -> None:
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        expected = mujoco.mj_stateSize(self.model, spec)
        if len(state) != expected:
            from dr_core.envs.exceptions import StateError

            raise StateError(f"physics state has {len(state)} values, this scene needs {expected}")
        mujoco.mj_setState(self.model, self.data, np.asarray(state, dtype=float), spec)
        mujoco.mj_forward(self.model, self.data)
