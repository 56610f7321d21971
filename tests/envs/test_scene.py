"""The tabletop scene: the Panda comes from the installed wheel, compiles, holds still."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

import dr_core.envs  # noqa: F401  (selects the headless GL backend before mujoco loads)

mujoco = pytest.importorskip("mujoco")

from dr_core.envs.exceptions import SceneError  # noqa: E402
from dr_core.envs.mujoco import objects as O  # noqa: E402
from dr_core.envs.mujoco.scene import ARM_JOINTS, CAMERAS, Sim, build_model, franka_assets_dir  # noqa: E402


def test_panda_assets_are_read_from_the_installed_wheel():
    path = franka_assets_dir()
    wheel = Path(next(iter(importlib.util.find_spec("gymnasium_robotics").submodule_search_locations)))
    assert wheel in path.parents
    assert (path / "chain.xml").is_file()
    repo = Path(__file__).resolve().parents[2]
    venv = repo / ".venv"  # the set-up's venv sits in the clone; the wheel's copy lives there
    copies = [p for p in repo.rglob("chain.xml") if venv not in p.parents]
    assert not copies, "the Panda MJCF must not be copied into the repo"


def test_scene_compiles_with_cameras_gravcomp_and_no_reflections():
    specs = [O.block("red"), O.bin_(), *O.cabinet()]
    model = build_model(specs)
    cams = {model.camera(i).name for i in range(model.ncam)}
    assert set(CAMERAS) <= cams
    panda = [b for b in range(model.nbody) if model.body(b).name.startswith("panda0")]
    assert panda and all(model.body_gravcomp[b] == 1.0 for b in panda)
    assert (model.mat_reflectance == 0).all()
    assert model.site("end_effector").id >= 0
    assert model.nu == 9  # 7 arm + 2 finger position actuators


def test_duplicate_object_names_are_refused():
    with pytest.raises(SceneError, match="unique"):
        build_model([O.block("red"), O.block("red")])


def test_arm_holds_its_pose_under_gravity():
    sim = Sim(build_model([]))
    q = [0.0, -0.4, 0.0, -2.45, 0.0, 0.5, 0.0]
    for i, j in enumerate(ARM_JOINTS):
        sim.set_joint_value(j, q[i])
    sim.data.ctrl[:7] = q
    sim.forward()
    p0, _ = sim.ee_pose()
    mujoco.mj_step(sim.model, sim.data, nstep=500)  # 1 s
    p1, _ = sim.ee_pose()
    assert abs(p1 - p0).max() < 2e-3


def test_unknown_body_names_list_the_objects():
    sim = Sim(build_model([O.block("red")]), [O.block("red")])
    with pytest.raises(SceneError, match="red_block"):
        sim.body_id("blue_block")
