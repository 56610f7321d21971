"""The restricted unpickler is a security boundary: RLBench data loads, anything else is refused."""

from __future__ import annotations

import os
import pickle
import sys
import types

import numpy as np
import pytest

from dr_core.decompose.importers.exceptions import UnsafePickleError
from dr_core.decompose.importers.rlbench_pickle import (
    RLBenchDemo,
    RLBenchObservation,
    allowed_globals,
    dumps_rlbench,
    safe_load,
    safe_loads,
)


def _demo() -> RLBenchDemo:
    obs = [
        RLBenchObservation(
            gripper_pose=np.arange(7.0) + i,
            gripper_open=float(i % 2),
            joint_velocities=np.zeros(7, np.float32),
            misc={"front_camera_near": np.float64(0.01), "front_camera_intrinsics": np.eye(3)},
            front_rgb=None,
        )
        for i in range(3)
    ]
    return RLBenchDemo(obs, random_seed=np.random.RandomState(0).get_state())


@pytest.mark.parametrize("protocol", [0, 1, 2, 3, 4, 5])
def test_rlbench_pickles_load_into_stand_ins_at_every_protocol(protocol):
    demo = safe_loads(dumps_rlbench(_demo(), protocol=protocol))
    assert isinstance(demo, RLBenchDemo) and len(demo) == 3
    assert isinstance(demo[1], RLBenchObservation)
    np.testing.assert_array_equal(demo[2].gripper_pose, np.arange(7.0) + 2)
    assert demo[1].misc["front_camera_near"] == pytest.approx(0.01)
    assert demo[0].joint_velocities.dtype == np.float32
    assert demo[0].wrist_rgb is None  # attributes older RLBench versions lack read as None


def test_pickles_written_by_real_rlbench_class_paths_load(monkeypatch):
    """Classes importable as rlbench.demo.Demo / rlbench.backend.observation.Observation, pickled
    by the standard pickler (as RLBench's dataset generator does), load into our stand-ins."""
    obs_mod = types.ModuleType("rlbench.backend.observation")
    demo_mod = types.ModuleType("rlbench.demo")

    class Observation:
        def __init__(self, **kw):
            self.__dict__.update(kw)

    class Demo:
        def __init__(self, observations):
            self._observations = observations
            self.random_seed = None

    Observation.__module__, Demo.__module__ = obs_mod.__name__, demo_mod.__name__
    Observation.__qualname__, Demo.__qualname__ = "Observation", "Demo"
    obs_mod.Observation, demo_mod.Demo = Observation, Demo
    for name, mod in [
        ("rlbench", types.ModuleType("rlbench")),
        ("rlbench.backend", types.ModuleType("rlbench.backend")),
        ("rlbench.backend.observation", obs_mod),
        ("rlbench.demo", demo_mod),
    ]:
        monkeypatch.setitem(sys.modules, name, mod)
    data = pickle.dumps(Demo([Observation(gripper_open=1.0, gripper_pose=np.ones(7))]))
    demo = safe_loads(data)
    assert isinstance(demo, RLBenchDemo) and demo[0].gripper_open == 1.0


def test_numpy_1x_module_names_load():
    # numpy 1.x wrote numpy.core.multiarray; protocol 2 spells globals as text we can rewrite.
    data = pickle.dumps(np.arange(4.0), protocol=2).replace(
        b"numpy._core.multiarray", b"numpy.core.multiarray"
    )
    np.testing.assert_array_equal(safe_loads(data), np.arange(4.0))


class _Evil:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_malicious_pickle_is_refused_and_nothing_runs(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "low_dim_obs.pkl"
    path.write_bytes(pickle.dumps([_Evil(marker)]))
    with pytest.raises(UnsafePickleError, match=r"refused to load global (posix|nt|os)\.system") as e:
        safe_load(path)
    assert "rlbench.demo.Demo" in str(e.value)  # the message lists what is allowed
    assert not marker.exists()


@pytest.mark.parametrize(
    "payload",
    [
        pickle.dumps(eval),  # builtins.eval
        b"cbuiltins\ngetattr\n(cbuiltins\nobject\nS'__subclasses__'\ntR.",
        b"c__builtin__\nexec\n(S'print(1)'\ntR.",
        b"csubprocess\nPopen\n(S'true'\ntR.",
        pickle.dumps(np.load),
    ],
)
def test_other_code_gadgets_are_refused(payload):
    with pytest.raises(UnsafePickleError, match="refused to load global"):
        safe_loads(payload)


def test_numpy_reconstruct_cannot_build_other_classes():
    # _reconstruct(subtype=<anything but ndarray>) would call that class's __new__.
    payload = b"cnumpy._core.multiarray\n_reconstruct\n(ccollections\nOrderedDict\n(I0\ntS'b'\ntR."
    with pytest.raises(UnsafePickleError, match="only build numpy.ndarray"):
        safe_loads(payload)


def test_allowed_globals_are_only_data():
    allowed = allowed_globals()
    assert "rlbench.backend.observation.Observation" in allowed
    assert not any(name.split(".")[0] in {"os", "posix", "subprocess", "sys"} for name in allowed)
    assert "builtins.eval" not in allowed and "builtins.getattr" not in allowed
