"""Fuzzing the untrusted-input boundaries: only DRError subclasses may escape.

Targets: the LLM reply parser, the robot action text, the config (dict and TOML text),
stored library metadata and keyframe rows, and RLBench episode folders (pickle bytes mutated
from real files, and random values pickled into each file). Example counts stay small so the
module runs in well under 30 s on a loaded 2-core machine.
"""

from __future__ import annotations

import json
import pickle
import shutil
import sqlite3

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dr_core.config import DRConfig
from dr_core.data.store import LibraryMetadata, LibraryStore
from dr_core.decompose.importers.rlbench import find_episodes, import_episode
from dr_core.decompose.importers.rlbench_pickle import (
    RLBenchDemo,
    RLBenchObservation,
    dumps_rlbench,
    safe_loads,
)
from dr_core.exceptions import ConfigError, DRError
from dr_core.recompose.prompting import parse_actions
from dr_core.workbench.robot import parse_actions_text
from tests.rlbench_fixture import write_dataset
from tests.security.conftest import make_library
from tests.security.toml_mutations import mutated_toml

CODEC = DRConfig().codec.make_codec()  # the config's codec

FUZZ = settings(
    max_examples=150,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
FEW = settings(FUZZ, max_examples=60)

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=12), inner, max_size=5),
    max_leaves=25,
)
reply_text = st.text(
    alphabet=st.sampled_from(list("[]{},.-+ 0123456789eEnaNIfity\n\tGrasp_()'\"")), max_size=300
)


def only_dr_errors(fn, *args):
    try:
        fn(*args)
    except DRError:
        pass


@FUZZ
@given(reply_text | st.text(max_size=200))
def test_reply_parser(reply):
    r = parse_actions(reply, CODEC)
    assert all(len(i.message) < 400 for i in r.issues)


@FUZZ
@given(reply_text)
def test_robot_action_text(text):
    only_dr_errors(parse_actions_text, text, CODEC)


def _near_config():
    numbers = st.integers(-(10**20), 10**20) | st.floats() | st.text(max_size=5) | st.booleans()
    codec = st.fixed_dictionaries(
        {},
        optional={
            "voxels": numbers,
            "rot_step_deg": numbers,
            "bounds_min": st.lists(numbers, max_size=4),
            "bounds_max": st.lists(numbers, max_size=4),
            "rotation_rounding": st.text(max_size=6) | st.sampled_from(["floor", "round"]),
        },
    )
    retrieval = st.dictionaries(
        st.sampled_from(["alpha", "lam", "beta", "gamma", "k_sim", "k_cov", "gap_only", "x"]),
        numbers,
        max_size=4,
    )
    return st.fixed_dictionaries({}, optional={"codec": codec, "retrieval": retrieval}) | json_values


def only_config_errors(fn, *args):
    """A config either loads or is refused with a one-line ConfigError; nothing else escapes."""
    try:
        fn(*args)
    except ConfigError as e:
        assert "\n" not in str(e) and len(str(e)) < 600, str(e)[:300]


@FUZZ
@given(_near_config())
def test_config_dicts(data):
    only_config_errors(DRConfig.from_dict, data)


@FEW
@given(
    st.text(max_size=200)
    | st.sampled_from(["[codec]\nvoxels = inf\n", "[codec]\nbounds_min = [nan, 0, 0]\n", "[a]\n[a]\n"])
)
def test_config_toml_text(tmp_path, text):
    p = tmp_path / "c.toml"
    p.write_bytes(text.encode("utf-8", "surrogatepass"))  # lone surrogates: not UTF-8
    only_config_errors(DRConfig.from_toml, p)


@FEW
@given(st.integers(0, 2**32 - 1))
def test_mutated_config_files(tmp_path, seed):
    """Mutations of the default config (hostile values, deep nesting, huge integers, junk)."""
    p = tmp_path / "c.toml"
    p.write_bytes(mutated_toml(seed))
    only_config_errors(DRConfig.from_toml, p)


def _near_metadata():
    good = make_library.__globals__["make_meta"]().to_dict()
    field = st.sampled_from(sorted(good))
    return json_values | st.builds(lambda k, v: {**good, k: v}, field, json_values)


@FUZZ
@given(_near_metadata())
def test_library_metadata_dicts(data):
    only_dr_errors(LibraryMetadata.from_dict, data)


@pytest.fixture(scope="module")
def stored(tmp_path_factory):
    return make_library(tmp_path_factory.mktemp("fuzz") / "lib")


@FEW
@given(
    st.sampled_from(["metadata", "schema_version", "format"]),
    json_values.map(json.dumps) | st.text(max_size=40),
)
def test_stored_metadata_rows(stored, tmp_path_factory, key, value):
    lib = tmp_path_factory.mktemp("meta") / "lib"
    shutil.copytree(stored, lib)
    with sqlite3.connect(lib / "library.db") as c:
        c.execute("UPDATE meta SET value = ? WHERE key = ?", (value, key))
    try:
        LibraryStore.open(lib).close()
    except DRError:
        pass


@FEW
@given(json_values.map(json.dumps) | st.text(max_size=40))
def test_stored_keyframe_rows(stored, tmp_path_factory, data):
    lib = tmp_path_factory.mktemp("kf") / "lib"
    shutil.copytree(stored, lib)
    with sqlite3.connect(lib / "library.db") as c:
        c.execute("UPDATE keyframes SET data = ? WHERE idx = 1", (data,))
    with LibraryStore.open(lib) as store:
        only_dr_errors(store.get_demo, "pick-0000")


@pytest.fixture(scope="module")
def episode(tmp_path_factory):
    root = tmp_path_factory.mktemp("fuzz_rlbench")
    write_dataset(root, episodes=1, size=16)
    ref = find_episodes(root)[0]
    return ref, {
        n: (ref.path / n).read_bytes()
        for n in ("low_dim_obs.pkl", "variation_descriptions.pkl", "variation_number.pkl")
    }


@FUZZ
@given(st.data())
def test_mutated_pickles(episode, data):
    _, files = episode
    blob = bytearray(data.draw(st.sampled_from(sorted(files.values()))))
    for _ in range(data.draw(st.integers(1, 6))):
        i = data.draw(st.integers(0, len(blob) - 1))
        blob[i] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(1, len(blob)))
    only_dr_errors(safe_loads, bytes(blob[:cut]))


@FEW
@given(
    st.sampled_from(["low_dim_obs.pkl", "variation_descriptions.pkl", "variation_number.pkl"]),
    json_values | st.binary(max_size=64),
)
def test_episode_folders(episode, tmp_path_factory, name, value):
    ref, files = episode
    path = tmp_path_factory.mktemp("ep") / "episode0"
    shutil.copytree(ref.path, path)
    (path / name).write_bytes(value if isinstance(value, bytes) else pickle.dumps(value, protocol=2))
    only_dr_errors(import_episode, type(ref)(path=path, task=ref.task, episode=0, root=path.parent.resolve()))


attribute_values = (
    json_values | st.lists(st.floats(), min_size=7, max_size=7) | st.sampled_from([None, [[]] * 7, "nan"])
)


@FEW
@given(
    st.lists(
        st.dictionaries(
            st.sampled_from(["gripper_pose", "gripper_open", "joint_velocities", "joint_positions", "misc"]),
            attribute_values,
            max_size=5,
        ),
        min_size=1,
        max_size=3,
    )
)
def test_episode_observations(episode, tmp_path_factory, observations):
    """Well-formed RLBench pickles whose Observation attributes hold anything."""
    ref, _ = episode
    path = tmp_path_factory.mktemp("obs") / "episode0"
    shutil.copytree(ref.path, path)
    demo = RLBenchDemo([RLBenchObservation(**o) for o in observations])
    (path / "low_dim_obs.pkl").write_bytes(dumps_rlbench(demo))
    only_dr_errors(import_episode, type(ref)(path=path, task=ref.task, episode=0, root=path.parent.resolve()))


def _near_demo():
    from tests.security.conftest import make_demo

    d = make_demo().to_dict()
    kf = d["keyframes"][1]
    return (
        json_values
        | st.builds(lambda k, v: {**d, k: v}, st.sampled_from(sorted(d)), json_values)
        | st.builds(
            lambda k, v: {**d, "keyframes": [d["keyframes"][0], {**kf, k: v}]},
            st.sampled_from(sorted(kf)),
            json_values,
        )
    )


@FUZZ
@given(_near_demo())
def test_demo_records(data):
    """Demo records as library JSON files hold them."""
    from dr_core.data.records import Demo

    only_dr_errors(Demo.from_dict, data)
