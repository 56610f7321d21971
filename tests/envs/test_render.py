"""Headless rendering: RGB, depth and named segmentation per camera."""

from __future__ import annotations

import numpy as np
import pytest

from dr_core.envs.mujoco.render import render_available

OK, WHY = render_available()
pytestmark = pytest.mark.skipif(not OK, reason=f"no headless GL backend: {WHY}")


def test_observation_images_depth_and_masks():
    from dr_core.envs import make_env

    env = make_env("put_block_in_bin", cameras=("front", "wrist", "overhead"), image_size=(96, 64))
    _, obs = env.reset(seed=0)
    for cam in ("front", "wrist", "overhead"):
        c = obs.cameras[cam]
        assert c.rgb.shape == (64, 96, 3) and c.rgb.dtype == np.uint8
        assert c.depth.shape == (64, 96) and np.isfinite(c.depth).all()
        assert c.segmentation.shape == (64, 96)
    assert obs.rgb("front").std() > 5  # not a blank frame
    names = obs.segmentation_names
    assert names[:3] == ("background", "table", "robot")
    for obj in ("bin", "table"):
        assert obs.mask("overhead", obj).sum() > 0, f"{obj} not visible from overhead"
    with pytest.raises(KeyError, match="segmented"):
        obs.mask("front", "teapot")
    with pytest.raises(KeyError, match="rendered"):
        obs.rgb("left_shoulder")
    kf = obs.to_keyframe(0)
    assert kf.images["front"].shape == (64, 96, 3) and set(kf.scene) == set(env.task.objects)
    env.close()


def test_render_can_be_turned_off():
    from dr_core.envs import make_env

    env = make_env("push_buttons", render=False)
    _, obs = env.reset(seed=0)
    assert obs.cameras == {}
    assert env.observe(render=True).cameras["front"].rgb is not None


def test_an_env_renders_only_the_images_it_is_asked_for():
    """What an evaluation renders (the encoder's front RGB) is the full render's front RGB."""
    from dr_core.envs import make_env
    from dr_core.envs.exceptions import EnvError

    full = make_env("close_drawer", image_size=(64, 64))
    lean = make_env("close_drawer", cameras=("front",), images=("rgb",), image_size=(64, 64))
    _, a = full.reset(seed=3)
    _, b = lean.reset(seed=3)
    assert set(b.cameras) == {"front"} and b.cameras["front"].depth is None
    assert b.cameras["front"].segmentation is None
    np.testing.assert_array_equal(a.rgb("front"), b.rgb("front"))
    p = b.gripper_pose
    action = lean.codec.encode((p.position[0], p.position[1], 0.3), p.quat_wxyz, b.gripper_open)
    step = lean.codec.decode(action)
    assert lean.step(step, render=False)[0].cameras == {}
    full.step(step, render=False)  # both envs one step on
    np.testing.assert_array_equal(full.step(step)[0].rgb("front"), lean.step(step)[0].rgb("front"))
    with pytest.raises(EnvError, match="images must name some of rgb, depth, segmentation"):
        make_env("close_drawer", images=("normals",))
    full.close()
    lean.close()


def test_rlbench_cameras_and_framing_show_every_object():
    """front and overhead frame the whole workspace: every object of every task, at reset, is
    in at least one of them; all five cameras render, and display renders come at 256 px."""
    from dr_core.envs import make_env, task_names
    from dr_core.envs.mujoco.scene import CAMERAS

    assert set(CAMERAS) == {"front", "overhead", "left_shoulder", "right_shoulder", "wrist"}
    for name in task_names():
        env = make_env(name, cameras=("front", "overhead"), image_size=(64, 64))
        _, obs = env.reset(seed=0)
        hidden = [
            o for o in env.task.objects if not (obs.mask("front", o).any() or obs.mask("overhead", o).any())
        ]
        assert not hidden, f"{name}: {hidden} seen by neither front nor overhead"
        env.close()
    env = make_env("close_jar", cameras=CAMERAS, image_size=(64, 64))
    _, obs = env.reset(seed=1)
    assert all(obs.rgb(c).std() > 5 for c in CAMERAS)
    display = env.render_display(("front", "overhead"), (256, 256))
    assert display["front"].shape == (256, 256, 3) and display["front"].std() > 5
