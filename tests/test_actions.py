"""The action codec of the paper's appendix: worked examples and property tests."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from dr_core.actions import EDGE_EPS, ActionCodec, quat_wxyz_to_xyzw, quat_xyzw_to_wxyz
from dr_core.exceptions import ActionError, ConfigError

CODEC = ActionCodec.rlbench()  # RLBench bounds, V = 100, Delta = 5
HALF_DIAG = float(np.linalg.norm(CODEC.resolution)) / 2


def test_worked_example_translation():
    # x: (0.2 - -0.3) / 0.01 = 50; y: (0.0 - -0.5) / 0.01 = 50; z: (1.234 - 0.6) / 0.01 = 63.4 -> 63
    a = CODEC.encode((0.2, 0.0, 1.234), (1, 0, 0, 0), True)
    assert a[:3] == (50, 50, 63)
    pos, _, _ = CODEC.decode(a)
    assert np.allclose(pos, (0.205, 0.005, 1.235))  # voxel centres


def test_worked_example_rotation_identity_and_flip():
    # Identity: all angles 0 -> (0 + 180) / 5 = 36.
    assert CODEC.encode((0.2, 0, 1), (1, 0, 0, 0), True)[3:6] == (36, 36, 36)
    # 180 deg about x: roll = 180 is the same angle as -180 -> bin 0 (wrapped, not clipped to 71).
    a = CODEC.encode((0.2, 0, 1), (0, 1, 0, 0), False)
    assert a[3:] == (0, 36, 36, 0)
    # 90 deg about z: yaw 90 -> 54.
    q = quat_xyzw_to_wxyz(Rotation.from_euler("z", 90, degrees=True).as_quat())
    assert CODEC.encode((0.2, 0, 1), q, True)[3:6] == (36, 36, 54)


def test_floor_binning_within_a_bin():
    # yaw 7.4 deg -> floor((7.4 + 180) / 5) = 37, decoded 5 * 37 - 180 = 5 deg.
    q = quat_xyzw_to_wxyz(Rotation.from_euler("xyz", [0, 0, 7.4], degrees=True).as_quat())
    a = CODEC.encode((0, 0, 1), q, True)
    assert a[5] == 37
    _, qd, _ = CODEC.decode(a)
    yaw = Rotation.from_quat(quat_wxyz_to_xyzw(qd)).as_euler("xyz", degrees=True)[2]
    assert yaw == pytest.approx(5.0)


def test_positions_outside_the_box_are_clipped():
    a = CODEC.encode((-5.0, 5.0, 0.6), (1, 0, 0, 0), True)
    assert a[:3] == (0, 99, 0)
    clipped, moved = CODEC.clip_position((-5.0, 0.0, 1.0))
    assert moved and clipped[0] == pytest.approx(-0.3)
    assert CODEC.clip_position((0.0, 0.0, 1.0)) == ((0.0, 0.0, 1.0), False)


def test_gripper_and_sign_of_quaternion():
    a = CODEC.encode((0, 0, 1), (0.9, 0.1, 0.2, 0.3), True)
    b = CODEC.encode((0, 0, 1), (-0.9, -0.1, -0.2, -0.3), False)
    assert a[:6] == b[:6] and a[6] == 1 and b[6] == 0


@pytest.mark.parametrize(
    "bad, needle",
    [
        ((1, 2, 3), "7 ints"),
        ((100, 0, 0, 0, 0, 0, 1), "ix=100 is out of range 0..99"),
        ((0, 0, 0, 72, 0, 0, 1), "iroll=72 is out of range 0..71"),
        ((0, 0, 0, 0, 0, 0, 2), "gripper=2 is out of range 0..1"),
        ((0, 0, 0.5, 0, 0, 0, 1), "iz must be an integer"),
        ((0, 0, "x", 0, 0, 0, 1), "iz must be an integer"),
    ],
)
def test_decode_rejects_bad_actions_naming_valid_ranges(bad, needle):
    with pytest.raises(ActionError) as e:
        CODEC.decode(bad)
    assert needle in str(e.value)
    assert "valid" in str(e.value) or "7 ints" in str(e.value)


def test_bad_codec_settings():
    with pytest.raises(ConfigError, match="bounds_max must exceed bounds_min"):
        ActionCodec((0, 0, 0), (1, 0, 1))
    with pytest.raises(ConfigError, match="divide 360"):
        ActionCodec.rlbench(rot_step_deg=7)
    with pytest.raises(ActionError, match="non-zero"):
        CODEC.encode((0, 0, 1), (0, 0, 0, 0), True)


# -- properties -------------------------------------------------------------------------------
positions = st.tuples(
    st.floats(-0.3, 0.7, exclude_max=True),
    st.floats(-0.5, 0.5, exclude_max=True),
    st.floats(0.6, 1.6, exclude_max=True),
)
quats = st.tuples(*[st.floats(-1, 1) for _ in range(4)]).filter(lambda q: np.linalg.norm(q) > 0.1)


@settings(max_examples=300, deadline=None)
@given(positions, quats, st.booleans())
def test_position_error_within_half_a_voxel_diagonal(p, q, g):
    pos, _, grip = CODEC.decode(CODEC.encode(p, q, g))
    assert np.linalg.norm(np.subtract(pos, p)) <= HALF_DIAG + 1e-9
    assert grip == g


def _circular_diff(a, b):
    return (np.asarray(a) - np.asarray(b) + 180.0) % 360.0 - 180.0


@settings(max_examples=300, deadline=None)
@given(positions, quats)
@example(p=(0.0, 0.0, 1.0), q=(0.0, 1.0, 0.25, 1.192092896e-07))  # roll 3e-6 deg below an edge
def test_rotation_error_within_delta_per_euler_angle(p, q):
    a = CODEC.encode(p, q, True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gimbal lock: scipy still returns a valid decomposition
        theta = Rotation.from_quat(quat_wxyz_to_xyzw(q)).as_euler("xyz", degrees=True)
    decoded = CODEC.bin_angles(np.array(a[3:6]))
    # Floor binning: the decoded angle is at most Delta below the true one (circularly); an
    # angle within the codec's edge epsilon (in bins) below an edge counts in the bin above.
    edge = EDGE_EPS * CODEC.rot_step_deg + 1e-9
    d = _circular_diff(theta, decoded)
    assert np.all(d >= -edge) and np.all(d <= CODEC.rot_step_deg + 1e-6)


# Canonical actions: every bin the decoder can produce whose Euler angles scipy gives back as
# they are, i.e. pitch strictly inside (-90, 90) (at +-90 roll and yaw are not unique).
canonical = st.tuples(
    st.integers(0, 99),
    st.integers(0, 99),
    st.integers(0, 99),
    st.integers(0, 71),
    st.integers(19, 53),
    st.integers(0, 71),
    st.integers(0, 1),
)


@settings(max_examples=500, deadline=None)
@given(canonical)
def test_encode_decode_round_trip(a):
    assert CODEC.encode(*CODEC.decode(a)) == a


@settings(max_examples=200, deadline=None)
@given(canonical)
def test_round_trip_on_a_non_cubic_workspace(a):
    codec = ActionCodec((-0.6, -0.4, 0.0), (0.6, 0.4, 0.9), voxels=100, rot_step_deg=5)
    assert codec.encode(*codec.decode(a)) == a


def test_decoded_quaternion_is_normalised_with_nonnegative_w():
    _, q, _ = CODEC.decode((1, 2, 3, 10, 40, 70, 0))
    assert np.linalg.norm(q) == pytest.approx(1.0) and q[0] >= 0


def test_encode_batch_matches_encode():
    rng = np.random.default_rng(0)
    p = rng.uniform(CODEC.bounds_min, CODEC.bounds_max, size=(50, 3))
    q = rng.normal(size=(50, 4))
    g = rng.integers(0, 2, size=50)
    batch = CODEC.encode_batch(p, q, g)
    assert [tuple(r) for r in batch] == [CODEC.encode(p[i], q[i], bool(g[i])) for i in range(50)]


@settings(max_examples=200, deadline=None)
@given(quats)
def test_geodesic_rotation_error_bounded_by_three_bins(q):
    # R = Rz(yaw) Ry(pitch) Rx(roll); each factor is off by at most Delta, and the geodesic
    # distance is bi-invariant, so the composed error is at most 3 * Delta.
    _, qd, _ = CODEC.decode(CODEC.encode((0.2, 0, 1), q, True))
    r = Rotation.from_quat(quat_wxyz_to_xyzw(q)).inv() * Rotation.from_quat(quat_wxyz_to_xyzw(qd))
    assert np.degrees(r.magnitude()) <= 3 * CODEC.rot_step_deg + 1e-6


# -- rotation rounding: floor (the paper's appendix) vs round (X-ICM's code) ------------------
def _xicm_bins(quat_wxyz):
    """X-ICM's quaternion_to_discrete_euler: w >= 0, scipy 'xyz', np.around((deg + 180) / 5), 72 -> 0."""
    q = np.asarray(quat_wxyz, dtype=float)
    q = q / np.linalg.norm(q)
    if q[0] < 0:
        q = -q
    euler = Rotation.from_quat(quat_wxyz_to_xyzw(q)).as_euler("xyz", degrees=True) + 180
    disc = np.around(euler / 5).astype(int)
    disc[disc == 72] = 0
    return [int(v) for v in disc]


def test_round_matches_x_icms_binning_and_wraps_72_to_0():
    codec = ActionCodec.rlbench(rotation_rounding="round")
    rng = np.random.default_rng(3)
    for q in Rotation.random(50, random_state=4).as_quat():
        wxyz = quat_xyzw_to_wxyz(q)
        assert list(codec.encode((0.2, 0.0, 1.0), wxyz, True)[3:6]) == _xicm_bins(wxyz)
    # 178 degrees of yaw: floor keeps bin 71, X-ICM rounds to 72, which wraps to 0
    q = quat_xyzw_to_wxyz(Rotation.from_euler("xyz", [0, 0, 178], degrees=True).as_quat())
    assert ActionCodec.rlbench().encode((0.2, 0.0, 1.0), q, True)[5] == 71
    assert codec.encode((0.2, 0.0, 1.0), q, True)[5] == 0
    assert rng is not None


def test_round_halves_the_mean_rotation_error():
    def mean_err(codec):
        errs = []
        for q in Rotation.random(200, random_state=7):
            a = codec.encode((0.2, 0.0, 1.0), quat_xyzw_to_wxyz(q.as_quat()), True)
            back = Rotation.from_quat(quat_wxyz_to_xyzw(codec.decode(a)[1]))
            errs.append(np.degrees((back.inv() * q).magnitude()))
        return float(np.mean(errs))

    floor, rnd = mean_err(ActionCodec.rlbench()), mean_err(ActionCodec.rlbench(rotation_rounding="round"))
    assert rnd < 0.7 * floor


@given(st.lists(st.integers(0, 71), min_size=3, max_size=3))
@settings(max_examples=60, deadline=None)
def test_round_encode_decode_round_trip(rot):
    codec = ActionCodec.rlbench(rotation_rounding="round")
    a = (10, 20, 30, rot[0], min(max(rot[1], 19), 53), rot[2], 1)  # off gimbal lock (pitch +-90)
    assert codec.encode(*codec.decode(a)) == a


def test_bad_rotation_rounding_names_the_valid_ones():
    with pytest.raises(ConfigError, match="floor, round"):
        ActionCodec.rlbench(rotation_rounding="ceil")
    assert ActionCodec.rlbench().with_rounding("round").rotation_rounding == "round"
