"""Tests of gimbalctl.kinematics: forward/inverse of R = Rz(pan) Ry(tilt) Rx(roll), both IK branches,
turn unwrapping, path continuity, poles, limits, UnreachableError, servo mapping, lock margin.

scipy quaternions are scalar-LAST by default; conversions here pass ``scalar_first=True``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation as R

from gimbalctl import rotation as rt
from gimbalctl.errors import ConfigError, GimbalError, UnreachableError
from gimbalctl.kinematics import GimbalKinematics, keyhole_half_angle_rad

N = 10_000
D = math.radians
INF = math.inf
UNLIMITED = GimbalKinematics(lower_rad=(-INF, -INF, -INF), upper_rad=(INF, INF, INF))


def rot_err(p, q):
    return float(np.max(rt.quat_angle(p, q)))


def quat_err_up_to_sign(p, q):
    """max over samples of min(|p - q|, |p + q|) (component-wise quaternion distance, sign-free)."""
    p = np.asarray(p).reshape(-1, 4)
    q = np.asarray(q).reshape(-1, 4)
    return float(np.max(np.minimum(np.linalg.norm(p - q, axis=1), np.linalg.norm(p + q, axis=1))))


@pytest.fixture(scope="module")
def kin():
    return GimbalKinematics()


@pytest.fixture(scope="module")
def rots():
    return R.random(N, random_state=2024)


# --------------------------------------------------------------------------------------------
# forward
# --------------------------------------------------------------------------------------------

def test_forward_matches_scipy_zyx(kin):
    joints = np.random.default_rng(0).uniform(-7, 7, size=(N, 3))
    ours = kin.forward(joints)
    theirs = R.from_euler("ZYX", joints).as_quat(scalar_first=True)
    assert rot_err(ours, theirs) < 1e-14
    assert ours.shape == (N, 3 + 1)
    assert kin.forward([0.1, 0.2, 0.3]).shape == (4,)


def test_forward_boresight(kin):
    pan, tilt = 0.6, 0.3
    q = kin.forward([pan, tilt, 1.1])
    b = rt.quat_rotate(q, [1.0, 0, 0])
    np.testing.assert_allclose(
        b, [math.cos(pan) * math.cos(tilt), math.sin(pan) * math.cos(tilt), -math.sin(tilt)], atol=1e-15
    )


# --------------------------------------------------------------------------------------------
# inverse: accuracy
# --------------------------------------------------------------------------------------------

def test_inverse_principal_matches_scipy(kin, rots):
    q = rots.as_quat(scalar_first=True)
    ours = np.array([kin.inverse(qq) for qq in q[:2000]])
    theirs = rots[:2000].as_euler("ZYX")
    assert np.max(np.abs((ours - theirs + np.pi) % (2 * np.pi) - np.pi)) < 1e-13


def test_forward_inverse_random_path(kin, rots):
    q = rots.as_quat(scalar_first=True)
    joints = kin.inverse(q)
    assert joints.shape == (N, 3)
    assert rot_err(kin.forward(joints), q) < 1e-9
    assert quat_err_up_to_sign(kin.forward(joints), q) < 1e-9
    assert kin.within_limits(joints).all()
    # -q gives the same joints
    np.testing.assert_allclose(kin.inverse(-q), joints, atol=1e-12)


def test_forward_inverse_random_single_with_random_near(kin, rots):
    q = rots.as_quat(scalar_first=True)[:3000]
    near = np.random.default_rng(1).uniform(-20, 20, size=(3000, 3))
    near[:, 1:] = np.clip(near[:, 1:], -np.pi, np.pi)
    for qq, nn in zip(q, near):
        j = kin.inverse(qq, near=nn)
        assert j.shape == (3,)
        assert rot_err(kin.forward(j), qq) < 1e-9
        assert kin.within_limits(j)


@pytest.mark.parametrize("sign", [1.0, -1.0])
@pytest.mark.parametrize("delta", [1e-6, 3e-7, 1e-7, 1e-8, 1e-9, 1e-10, 1e-12, 1e-14, 0.0, -1e-9, -1e-6])
def test_forward_inverse_near_both_poles(kin, sign, delta):
    rng = np.random.default_rng(int(1e6 * abs(delta)) + (7 if sign > 0 else 0))
    n = 500
    joints = np.column_stack([
        rng.uniform(-3, 3, n),                      # pan: non-zero outer angles
        np.full(n, sign * (np.pi / 2 - delta)),
        rng.uniform(-3, 3, n),                      # roll
    ])
    q = kin.forward(joints)
    near = joints + rng.normal(scale=0.5, size=(n, 3))
    near[:, 1:] = np.clip(near[:, 1:], -np.pi, np.pi)
    for qq, nn in zip(q, near):
        j = kin.inverse(qq, near=nn)
        assert np.isfinite(j).all()
        assert rot_err(kin.forward(j), qq) < 1e-9
    jp = kin.inverse(q)
    assert np.isfinite(jp).all()
    assert rot_err(kin.forward(jp), q) < 1e-9
    assert quat_err_up_to_sign(kin.forward(jp), q) < 1e-9
    # tilt itself stays accurate (no asin)
    tilt = kin.inverse(q[0])[1]
    assert abs(abs(math.cos(tilt)) - abs(math.cos(joints[0, 1]))) < 1e-15


@pytest.mark.parametrize("tilt", [np.pi / 2, -np.pi / 2])
def test_exact_pole_no_nan_and_pan_kept(kin, tilt):
    pan, roll = D(30), D(10)
    q = kin.forward([pan, tilt, roll])
    near = np.array([D(25), 0.3, D(-5)])
    j = kin.inverse(q, near=near)
    assert np.isfinite(j).all()
    assert j[0] == pytest.approx(near[0], abs=1e-15)  # pan kept where it is
    assert abs(math.cos(j[1])) < 1e-12
    # s = pan - roll at +90 deg, pan + roll at -90 deg (both poles)
    s = pan - roll if tilt > 0 else pan + roll
    s_out = j[0] - j[2] if tilt > 0 else j[0] + j[2]
    assert abs((s_out - s + np.pi) % (2 * np.pi) - np.pi) < 1e-12
    assert rot_err(kin.forward(j), q) < 1e-12
    # without `near`: pan 0, no NaN
    j0 = kin.inverse(q)
    assert np.isfinite(j0).all() and j0[0] == 0.0
    assert rot_err(kin.forward(j0), q) < 1e-12


@pytest.mark.parametrize("pole", [90.0, -90.0])
def test_exact_pole_on_a_path_keeps_pan(kin, pole):
    # straight along the tilt axis through the pole with pan fixed at 40 deg: the pole sample keeps pan
    tilts = np.radians(np.linspace(pole - 10, pole + 10, 21))  # includes the pole exactly
    joints = np.column_stack([np.full(21, D(40)), tilts, np.full(21, D(5))])
    q = kin.forward(joints)
    out = kin.inverse(q, near=joints[0])
    np.testing.assert_allclose(out, joints, atol=1e-9)


# --------------------------------------------------------------------------------------------
# inverse: continuity, turns, branches
# --------------------------------------------------------------------------------------------

def test_pan_path_170_to_minus_170_moves_20_degrees(kin):
    pans = np.radians(np.linspace(170, 190, 41))  # 190 == -170
    q = kin.forward(np.column_stack([pans, np.full(41, 0.2), np.full(41, -0.1)]))
    out = kin.inverse(q, near=[D(170), 0.2, -0.1])
    assert abs(out[-1, 0] - out[0, 0]) == pytest.approx(D(20), abs=1e-9)
    assert np.max(np.abs(np.diff(out[:, 0]))) < D(0.6)
    # the same for a single target from the current joints
    j = kin.inverse(kin.forward([D(-170), 0.2, -0.1]), near=[D(170), 0.2, -0.1])
    assert j[0] == pytest.approx(D(190), abs=1e-12)


def test_multi_turn_pan_unwraps_to_nearest_turn(kin):
    j = kin.inverse(kin.forward([D(10), 0.0, 0.0]), near=[D(3 * 360 + 5), 0.0, 0.0])
    assert j[0] == pytest.approx(D(3 * 360 + 10), abs=1e-12)
    # a spinning pan path accumulates turns
    pans = np.linspace(0, 6 * np.pi, 3001)
    out = kin.inverse(kin.forward(np.column_stack([pans, np.zeros_like(pans), np.zeros_like(pans)])))
    np.testing.assert_allclose(out[:, 0], pans, atol=1e-9)


def _random_smooth_path(rng, n_keys=6, samples_per_key=400):
    keys = R.random(n_keys, random_state=int(rng.integers(1 << 31))).as_quat(scalar_first=True)
    t = np.linspace(0, 1, samples_per_key, endpoint=False)
    path = np.concatenate([rt.slerp(keys[i], keys[i + 1], t) for i in range(n_keys - 1)])
    return path


@pytest.mark.parametrize("seed", range(8))
def test_random_smooth_paths_have_no_joint_jumps(seed):
    rng = np.random.default_rng(seed)
    q = _random_smooth_path(rng)
    kin = UNLIMITED
    out = kin.inverse(q)
    assert rot_err(kin.forward(out), q) < 1e-9
    step = rt.quat_angle(q[:-1], q[1:])
    # joint rates are bounded by (orientation rate) * cond(J) ~ 2 / |cos tilt| (docs/kinematics.md, "The Jacobian")
    cos_t = np.minimum(np.abs(np.cos(out[:-1, 1])), np.abs(np.cos(out[1:, 1])))
    bound = 3.0 * step / np.maximum(cos_t, 1e-300) + 1e-9
    jumps = np.abs(np.diff(out, axis=0))
    assert np.all(jumps.max(axis=1) <= bound)
    assert np.max(jumps) < 1.0 or np.min(cos_t) < 0.05


@pytest.mark.parametrize(
    "lower, upper",
    [
        ((-INF, -np.pi, -np.pi), (INF, np.pi, np.pi)),           # defaults
        ((-D(270), -D(90), -D(180)), (D(270), D(180), D(180))),   # finite multi-range limits
        ((-INF, -INF, -INF), (INF, INF, INF)),                   # unlimited
    ],
)
@pytest.mark.parametrize("kind", ["smooth", "random"])
def test_vectorised_path_equals_sequential_solves(lower, upper, kind):
    """The batch (vectorised) path solver makes exactly the greedy choice of solving one sample
    at a time near the previous solution."""
    kin = GimbalKinematics(lower_rad=lower, upper_rad=upper)
    rng = np.random.default_rng(11)
    if kind == "smooth":
        q = _random_smooth_path(rng, n_keys=5, samples_per_key=300)
    else:
        q = R.random(600, random_state=3).as_quat(scalar_first=True)
    near = np.array([0.1, 0.2, 0.3])
    batch = kin.inverse(q, near=near)
    ref = near
    seq = []
    for qq in q:
        ref = kin.inverse(qq, near=ref)
        seq.append(ref)
    np.testing.assert_allclose(batch, np.array(seq), atol=1e-9)
    assert kin.within_limits(batch).all()


def test_branch_b_chosen_when_allowed_and_nearer(kin):
    q = kin.forward([0.0, D(80), 0.0])
    j = kin.inverse(q, near=[D(180), D(100), D(180)])
    np.testing.assert_allclose(j, [D(180), D(100), D(180)], atol=1e-12)
    # tilt limited to +-90: branch B not allowed, so branch A even though B is nearer
    k90 = GimbalKinematics(lower_rad=(-INF, -D(90), -np.pi), upper_rad=(INF, D(90), np.pi))
    j = k90.inverse(q, near=[D(180), D(100), D(180)])
    assert j[1] == pytest.approx(D(80), abs=1e-12)
    assert abs(abs(j[2]) - 0.0) < 1e-12


def test_branch_b_over_the_top_when_the_pole_pass_is_one_step():
    # a 20 deg sweep Rx(0.1 deg) Ry(80) -> Rx(0.1 deg) Ry(100) passing 0.1 deg from the pole, sampled
    # so coarsely that branch A's 180 deg pan swing falls inside one step: branch B (tilt past 90)
    # is then the least-motion choice and pan barely moves.
    q0 = rt.quat_multiply(rt.quat_from_axis_angle([1, 0, 0], D(0.1)), rt.quat_from_axis_angle([0, 1, 0], D(80)))
    q1 = rt.quat_multiply(rt.quat_from_axis_angle([1, 0, 0], D(0.1)), rt.quat_from_axis_angle([0, 1, 0], D(100)))
    path = rt.slerp(q0, q1, np.linspace(0, 1, 20))
    wide = GimbalKinematics(lower_rad=(-INF, -D(90), -np.pi), upper_rad=(INF, D(180), np.pi))
    out = wide.inverse(path)
    assert np.ptp(out[:, 0]) < D(25)
    assert out[-1, 1] == pytest.approx(D(100), abs=D(0.01))
    # tilt limited to 90 deg: the keyhole, pan swings about 180 deg
    narrow = GimbalKinematics(lower_rad=(-INF, -D(90), -np.pi), upper_rad=(INF, D(90), np.pi))
    out = narrow.inverse(path)
    assert np.ptp(out[:, 0]) > D(170)
    assert np.max(out[:, 1]) <= D(90)
    # finely sampled, the greedy per-sample choice follows branch A continuously (it does not
    # anticipate the pole: that is the planner's job) and stays exact
    fine = rt.slerp(q0, q1, np.linspace(0, 1, 2000))
    out = wide.inverse(fine)
    assert np.max(np.abs(np.diff(out, axis=0))) < D(6)
    assert rot_err(wide.forward(out), fine) < 1e-9


def test_finite_pan_limits_choose_turn_copies_inside():
    k = GimbalKinematics(lower_rad=(-D(200), -D(90), -np.pi), upper_rad=(D(200), D(90), np.pi))
    # nearest copy of -170 to 190 is 190, inside the limits
    j = k.inverse(k.forward([D(-170), 0, 0]), near=[D(190), 0, 0])
    assert j[0] == pytest.approx(D(190), abs=1e-12)
    # nearest copy of -150 to 190 is 210, outside: take -150
    j = k.inverse(k.forward([D(-150), 0, 0]), near=[D(190), 0, 0])
    assert j[0] == pytest.approx(D(-150), abs=1e-12)
    # a path that would need pan past 200 deg unwinds instead of leaving the limits
    pans = np.radians(np.linspace(150, 250, 101))
    out = k.inverse(k.forward(np.column_stack([pans, np.zeros(101), np.zeros(101)])), near=[D(150), 0, 0])
    assert k.within_limits(out).all()
    assert rot_err(k.forward(out), k.forward(np.column_stack([pans, np.zeros(101), np.zeros(101)]))) < 1e-9


# --------------------------------------------------------------------------------------------
# unreachable
# --------------------------------------------------------------------------------------------

def test_unreachable_when_limits_exclude_every_branch():
    k = GimbalKinematics(lower_rad=(-D(90), -D(30), -D(30)), upper_rad=(D(90), D(30), D(30)))
    q = k.forward([0.0, D(50), 0.0])
    with pytest.raises(UnreachableError, match=r"unreachable.*20\.000 deg away") as info:
        k.inverse(q)
    assert info.value.distance_rad == pytest.approx(D(20), abs=1e-9)
    assert isinstance(info.value, GimbalError) and isinstance(info.value, ValueError)
    assert info.value.index is None
    np.testing.assert_allclose(info.value.nearest_joints, [0, D(30), 0], atol=1e-9)


def test_unreachable_on_a_path_names_the_sample():
    k = GimbalKinematics(lower_rad=(-D(90), -D(30), -D(30)), upper_rad=(D(90), D(30), D(30)))
    tilts = np.radians(np.linspace(0, 40, 41))
    q = k.forward(np.column_stack([np.zeros(41), tilts, np.zeros(41)]))
    with pytest.raises(UnreachableError, match=r"path sample 31.*1\.000 deg away") as info:
        k.inverse(q)
    assert info.value.index == 31


def test_reachable_orientation_distance_is_zero():
    k = GimbalKinematics(lower_rad=(-D(90), -D(30), -D(30)), upper_rad=(D(90), D(30), D(30)))
    j, dist = k.nearest_reachable(k.forward([0.2, 0.1, -0.3]))
    assert dist < 1e-9


# --------------------------------------------------------------------------------------------
# servos, limits, lock margin, keyhole
# --------------------------------------------------------------------------------------------

def test_servo_mapping_round_trip():
    k = GimbalKinematics(signs=(1, -1, -1), zero_offsets_rad=(0.5, -1.0, np.pi))
    joints = np.random.default_rng(2).uniform(-3, 3, size=(100, 3))
    servo = k.to_servo(joints)
    np.testing.assert_allclose(servo, joints * [1, -1, -1] + [0.5, -1.0, np.pi])
    np.testing.assert_allclose(k.from_servo(servo), joints, atol=1e-15)


def test_within_limits():
    k = GimbalKinematics(lower_rad=(-1, -0.5, -2), upper_rad=(1, 0.5, 2))
    assert k.within_limits([0, 0, 0])
    assert not k.within_limits([0, 0.6, 0])
    np.testing.assert_array_equal(k.within_limits([[0, 0, 0], [1.1, 0, 0], [1, 0.5, 2]]), [True, False, True])
    np.testing.assert_array_equal(k.lower_rad, [-1, -0.5, -2])


@pytest.mark.parametrize(
    "tilt_deg, margin_deg",
    [(0, 90), (90, 0), (-90, 0), (80, 10), (-75, 15), (180, 90), (100, 10), (270, 0), (-180, 90)],
)
def test_lock_margin(kin, tilt_deg, margin_deg):
    assert kin.lock_margin([1.0, D(tilt_deg), 2.0]) == pytest.approx(D(margin_deg), abs=1e-12)


def test_lock_margin_vectorised_and_exact_near_pole(kin):
    m = kin.lock_margin(np.array([[0, np.pi / 2 - 1e-12, 0], [0, 0.1, 0]]))
    assert m.shape == (2,)
    assert m[0] == pytest.approx(1e-12, rel=1e-3)


def test_keyhole_half_angle_worked_numbers():
    # docs/gimbal-lock.md, "The keyhole": XM430-W350 4.82 rad/s, 10 rad/s^2, 1 rad/s -> 14.6 deg (accel dominates)
    assert math.degrees(keyhole_half_angle_rad(1.0, 4.82, 10.0)) == pytest.approx(14.6, abs=0.05)
    assert math.degrees(math.asin(1 / 4.82)) == pytest.approx(12.0, abs=0.05)
    # velocity dominated, and saturation at 90 deg
    assert keyhole_half_angle_rad(1.0, 2.0, 1000.0) == pytest.approx(math.asin(0.5))
    assert keyhole_half_angle_rad(5.0, 2.0, 1e9) == pytest.approx(math.pi / 2)
    np.testing.assert_allclose(keyhole_half_angle_rad(np.array([0.0, 1.0]), 4.82, 10.0),
                               [0.0, math.sqrt(0.65 / 10)])
    with pytest.raises(ValueError, match="max_accel_rad_s2"):
        keyhole_half_angle_rad(1.0, 4.82, 0.0)


# --------------------------------------------------------------------------------------------
# input errors
# --------------------------------------------------------------------------------------------

def test_inverse_bad_inputs(kin):
    with pytest.raises(ValueError, match=r"q must be a non-zero quaternion; got q = \[0\.0, 0\.0, 0\.0, 0\.0\]"):
        kin.inverse([0, 0, 0, 0])
    with pytest.raises(ValueError, match=r"q must be finite; got q\[1\] = \[nan, 0\.0, 0\.0, 1\.0\]"):
        kin.inverse([[1, 0, 0, 0], [np.nan, 0, 0, 1]])
    with pytest.raises(ValueError, match=r"q must be a non-zero quaternion; got q\[2\]"):
        kin.inverse([[1, 0, 0, 0], [1, 0, 0, 0], [0, 0, 0, 0]])
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 4\).*got shape \(3,\)"):
        kin.inverse([1, 0, 0])
    with pytest.raises(ValueError, match=r"near must be finite"):
        kin.inverse([1, 0, 0, 0], near=[0, np.inf, 0])
    with pytest.raises(ValueError, match=r"near must have shape \(3,\)"):
        kin.inverse([1, 0, 0, 0], near=[[0, 0, 0]])
    with pytest.raises(ValueError, match=r"joints must be finite"):
        kin.forward([0, np.nan, 0])


def test_constructor_errors():
    with pytest.raises(ConfigError, match=r"signs must each be \+1 or -1; got \[1\.0, 2\.0, 1\.0\]"):
        GimbalKinematics(signs=(1, 2, 1))
    with pytest.raises(ConfigError, match=r"tilt limits must satisfy lower_rad <= upper_rad.*lower_rad\[1\] = 1\.0"):
        GimbalKinematics(lower_rad=(-1, 1.0, -1), upper_rad=(1, 0.5, 1))
    with pytest.raises(ConfigError, match=r"zero_offsets_rad must be 3 numbers"):
        GimbalKinematics(zero_offsets_rad=(0, 0))


def test_non_unit_and_batched_shapes(kin):
    q = kin.forward([[0.1, 0.2, 0.3], [0.4, -0.5, 0.6]]) * 3.0
    out = kin.inverse(q)
    np.testing.assert_allclose(out, [[0.1, 0.2, 0.3], [0.4, -0.5, 0.6]], atol=1e-14)
    out3 = kin.inverse(q.reshape(1, 2, 4))
    assert out3.shape == (1, 2, 3)


# --------------------------------------------------------------------------------------------
# properties
# --------------------------------------------------------------------------------------------

angle = st.floats(-math.pi, math.pi, allow_nan=False)


@settings(deadline=None, max_examples=300, derandomize=True)
@given(st.floats(-20, 20), st.floats(-1.55, 1.55), angle)
def test_property_inverse_near_true_joints_returns_them(pan, tilt, roll):
    kin = GimbalKinematics(lower_rad=(-INF, -np.pi, -INF), upper_rad=(INF, np.pi, INF))
    j = np.array([pan, tilt, roll])
    out = kin.inverse(kin.forward(j), near=j)
    tol = 1e-13 / max(math.cos(tilt), 1e-3) + 1e-13 * abs(pan)
    np.testing.assert_allclose(out, j, atol=tol)


@settings(deadline=None, max_examples=300, derandomize=True)
@given(st.floats(-20, 20), st.floats(-math.pi, math.pi), angle, st.floats(-6, 6), st.floats(-3, 3), angle)
def test_property_solution_is_nearest_candidate(pan, tilt, roll, npan, ntilt, nroll):
    kin = GimbalKinematics()
    q = kin.forward([pan, tilt, roll])
    near = np.array([npan, ntilt, nroll])
    out = kin.inverse(q, near=near)
    assert rot_err(kin.forward(out), q) < 1e-9
    assert kin.within_limits(out)
    if kin.lock_margin(out) > 1e-6:
        # no turn copy of either branch within limits is nearer than the answer
        a = kin.inverse(q)
        b = np.array([a[0] + np.pi, np.pi - a[1], a[2] + np.pi])
        k = np.stack(np.meshgrid(np.arange(-5, 6), [-1, 0, 1], [-1, 0, 1], indexing="ij"), -1).reshape(-1, 3)
        cands = np.concatenate([a + 2 * np.pi * k, b + 2 * np.pi * k])
        cands = cands[kin.within_limits(cands)]
        best = float(np.min(np.sum((cands - near) ** 2, axis=1)))
        assert float(np.sum((out - near) ** 2)) <= best + 1e-9


limit_pair = st.one_of(
    st.just((-INF, INF)),
    st.tuples(st.floats(-8.0, 0.0), st.floats(0.0, 8.0)),
    st.tuples(st.floats(-8.0, 0.0), st.just(INF)),
)


@settings(deadline=None, max_examples=50, derandomize=True)
@given(limit_pair, limit_pair, limit_pair, st.integers(0, 2**31 - 1), st.booleans(), st.floats(0.01, 0.5))
def test_property_batch_equals_sequential_with_random_limits(lp, lt, lr, seed, smooth, step):
    """The vectorised path solver makes the same choices (or raises at the same sample) as solving
    one sample at a time near the previous answer, for arbitrary limits."""
    kin = GimbalKinematics(lower_rad=(lp[0], lt[0], lr[0]), upper_rad=(lp[1], lt[1], lr[1]))
    rng = np.random.default_rng(seed)
    n = 80
    if smooth:
        # a random walk in orientation with random step sizes
        axes = rng.normal(size=(n, 3))
        steps = rt.quat_from_axis_angle(axes, rng.uniform(0, step, n))
        q = [np.array([1.0, 0, 0, 0])]
        for s in steps[1:]:
            q.append(rt.quat_multiply(s, q[-1]))
        q = np.array(q)
    else:
        q = R.random(n, random_state=seed).as_quat(scalar_first=True)
    near = np.clip(np.zeros(3), kin.lower_rad, kin.upper_rad)
    seq, err_seq = [], None
    ref = near
    for i, qq in enumerate(q):
        try:
            ref = kin.inverse(qq, near=ref)
        except UnreachableError:
            err_seq = i
            break
        seq.append(ref)
    try:
        batch = kin.inverse(q, near=near)
    except UnreachableError as exc:
        assert exc.index == err_seq
        return
    assert err_seq is None
    np.testing.assert_allclose(batch, np.array(seq), atol=1e-9)
    assert kin.within_limits(batch).all()
    assert rot_err(kin.forward(batch), q) < 1e-9


def test_huge_and_tiny_quaternion_components(kin):
    j = np.array([0.3, -0.2, 0.1])
    q = kin.forward(j)
    np.testing.assert_allclose(kin.inverse(q * 1e300), j, atol=1e-14)
    np.testing.assert_allclose(kin.inverse(np.stack([q, q]) * 1e300), [j, j], atol=1e-14)
    np.testing.assert_allclose(kin.inverse(q * 1e-150), j, atol=1e-14)


def test_q_and_minus_q_give_bit_identical_joints(kin, rots):
    q = rots.as_quat(scalar_first=True)[:2000]
    q[:5, 0] = 0.0  # include w == 0 ties
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    near = np.array([0.3, -0.2, 0.1])
    np.testing.assert_array_equal(kin.inverse(q, near=near), kin.inverse(-q, near=near))
    for qq in q[:50]:
        np.testing.assert_array_equal(kin.inverse(qq, near=near), kin.inverse(-qq, near=near))


def test_jacobian_matches_numerical_derivative(kin):
    rng = np.random.default_rng(8)
    joints = rng.uniform(-3, 3, size=(50, 3))
    jac = kin.jacobian(joints)
    assert jac.shape == (50, 3, 3)
    np.testing.assert_allclose(np.linalg.det(jac), -np.cos(joints[:, 1]), atol=1e-14)
    h = 1e-6
    q0 = kin.forward(joints)
    for k in range(3):
        dj = joints.copy()
        dj[:, k] += h
        # world-frame angular velocity: 2 * vec(dq * conj(q)) / h
        dq = rt.quat_multiply(kin.forward(dj), rt.quat_conjugate(q0))
        omega = 2.0 * dq[:, 1:] * np.sign(dq[:, :1]) / h
        np.testing.assert_allclose(omega, jac[:, :, k], atol=1e-5)


def test_joint_rates_invert_the_jacobian(kin):
    rng = np.random.default_rng(18)
    joints = rng.uniform(-3, 3, size=(200, 3))
    omega = rng.normal(size=(200, 3))
    rates = kin.joint_rates(joints, omega)
    assert rates.shape == (200, 3)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", kin.jacobian(joints), rates), omega,
                               rtol=0, atol=1e-12 / np.abs(np.cos(joints[:, 1])).min())
    np.testing.assert_allclose(rates, np.linalg.solve(kin.jacobian(joints), omega[:, :, None])[:, :, 0],
                               rtol=1e-9, atol=1e-9)
    # the joint-space rates of a known motion come back (through the angular velocity of forward)
    qdot_true = rng.normal(size=(200, 3))
    h = 1e-6
    qp, qm = kin.forward(joints + h * qdot_true), kin.forward(joints - h * qdot_true)
    w = rt.angular_velocity(kin.forward(joints), (qp - qm) / (2 * h))
    np.testing.assert_allclose(kin.joint_rates(joints, w), qdot_true, atol=1e-6)
    # broadcasting one pose against many omegas, and the static call
    np.testing.assert_array_equal(GimbalKinematics.joint_rates(joints[0], omega),
                                  kin.joint_rates(np.broadcast_to(joints[0], (200, 3)), omega))


def test_joint_rates_are_nan_at_the_pole_and_validate():
    kin = GimbalKinematics()
    out = kin.joint_rates([[0.3, np.pi / 2, 0.1], [0.3, 0.2, 0.1]], [[0.1, 0.2, 0.3], [0.1, 0.2, 0.3]])
    assert np.isnan(out[0]).all() and np.isfinite(out[1]).all()
    with pytest.raises(ValueError, match=r"omega must have shape \(\.\.\., 3\)"):
        kin.joint_rates([0.0, 0.0, 0.0], [1.0, 2.0])
    with pytest.raises(ValueError, match=r"joints must be finite"):
        kin.joint_rates([0.0, np.nan, 0.0], [1.0, 2.0, 3.0])


def test_forward_is_the_zyx_euler_chain_bit_for_bit():
    # forward is rotation.euler_to_quat(joints, "ZYX") written out; the products of the elementary
    # quaternions' zeros are exact, so the two agree to the last bit
    rng = np.random.default_rng(21)
    joints = np.concatenate([rng.uniform(-7, 7, size=(5000, 3)),
                             np.radians(rng.integers(-360, 361, size=(2000, 3)).astype(float))])
    np.testing.assert_array_equal(GimbalKinematics().forward(joints), rt.euler_to_quat(joints, "ZYX"))


def test_orientation_lock_margin_is_the_joint_margin_to_full_precision():
    rng = np.random.default_rng(22)
    joints = rng.uniform(-7, 7, size=(20000, 3))
    # 2000 poses within ~1e-9 rad of the pole
    joints[:2000, 1] = rng.choice([-1.0, 1.0], 2000) * np.pi / 2 + rng.normal(size=2000) * 1e-9
    kin = GimbalKinematics()
    q = kin.forward(joints)
    np.testing.assert_allclose(kin.orientation_lock_margin(q), kin.lock_margin(joints), rtol=0, atol=2e-15)
    # either branch, either sign, any norm, any batch shape
    other = joints + np.array([np.pi, 0.0, np.pi]) * [1, 0, 1]
    other[:, 1] = np.pi - joints[:, 1]
    np.testing.assert_allclose(kin.orientation_lock_margin(-3.0 * kin.forward(other)).reshape(-1),
                               kin.lock_margin(joints), rtol=0, atol=2e-15)
    assert kin.orientation_lock_margin(q.reshape(100, 200, 4)).shape == (100, 200)
    with pytest.raises(ValueError, match=r"non-zero quaternion"):
        kin.orientation_lock_margin([0.0, 0.0, 0.0, 0.0])


def test_other_branch_is_the_same_rotation_nearest_the_reference():
    rng = np.random.default_rng(23)
    kin = GimbalKinematics()
    joints = rng.uniform(-4, 4, size=(500, 3))
    near = np.array([10.0, -0.5, -7.0])
    b = kin.other_branch(joints, near)
    assert rt.quat_angle(kin.forward(b), kin.forward(joints)).max() < 1e-14
    np.testing.assert_allclose(np.mod(b[:, 1] + joints[:, 1], 2 * np.pi), np.pi, atol=1e-12)
    assert np.all(np.abs(b - near) <= np.pi + 1e-12)              # the nearest turn copy of every joint
    # twice is the identity (up to whole turns: pan and roll each gain 2 pi without a reference)
    np.testing.assert_allclose(kin.other_branch(kin.other_branch(joints), joints), joints, atol=1e-14)
    np.testing.assert_allclose(kin.other_branch(kin.other_branch(joints)) - joints,
                               np.broadcast_to([2 * np.pi, 0, 2 * np.pi], joints.shape),
                               atol=1e-14)


def test_reachable_agrees_with_inverse():
    """reachable(q) is True exactly where a lone inverse(q) finds a solution within the limits."""
    kin = GimbalKinematics(lower_rad=np.radians([-720.0, -120.0, -170.0]),
                           upper_rad=np.radians([720.0, 120.0, 170.0]))
    rng = np.random.default_rng(5)
    q = rng.normal(size=(3000, 4))
    got = kin.reachable(q)
    want = np.ones(len(q), dtype=bool)
    for i, qi in enumerate(q):
        try:
            kin.inverse(qi)
        except UnreachableError:
            want[i] = False
    assert np.array_equal(got, want)
    assert 0.01 < 1 - want.mean() < 0.5                     # both answers occur (about 5 % unreachable)
    assert kin.reachable(q.reshape(3, 1000, 4)).shape == (3, 1000)
    with pytest.raises(ValueError):
        kin.reachable([0.0, 0.0, 0.0, 0.0])


# --------------------------------------------------------------------------------------------
# the block-fused path solver: block boundaries, short paths, error precedence, threads
# --------------------------------------------------------------------------------------------

def _sequential(kin, q, near):
    ref, seq = near, []
    for i, qq in enumerate(q):
        try:
            ref = kin.inverse(qq, near=ref)
        except UnreachableError as exc:
            raise UnreachableError(str(exc), index=i) from None
        seq.append(ref)
    return np.array(seq)


def assert_batch_is_sequential(kin, q, near, atol=1e-9, rtol=0.0):
    """The batch solve of ``q`` equals ``_sequential`` (or fails at the same sample); the batch (or None)."""
    try:
        seq = _sequential(kin, q, near).reshape(-1, 3)
    except UnreachableError as exc:
        with pytest.raises(UnreachableError) as info:
            kin.inverse(q, near=near)
        assert info.value.index == exc.index
        return None
    batch = kin.inverse(q, near=near)
    np.testing.assert_allclose(batch, seq, atol=atol, rtol=rtol)
    assert kin.within_limits(batch).all()
    return batch


@pytest.mark.parametrize("weights", [(1.0, 1.0, 1.0), (1.0, 4.0, 0.25)])
def test_long_path_across_blocks_equals_sequential_solves(weights):
    """More than two 8192-sample blocks, with pole passes, pan wraps, branch switches and a limit: the batch
    equals solving one sample at a time (the stretches are cut at every block boundary)."""
    kin = GimbalKinematics(lower_rad=(-D(400), -np.pi, -np.pi), upper_rad=(D(400), np.pi, np.pi), weights=weights)
    rng = np.random.default_rng(5)
    q = _random_smooth_path(rng, n_keys=26, samples_per_key=800)[:19_000]   # 19 000 samples: 3 blocks
    assert_batch_is_sequential(kin, q, np.array([0.2, 0.1, -0.1]), rtol=1e-7)


@pytest.mark.parametrize("n", [1, 2, 15, 16, 17, 40, 8191, 8192, 8193])
def test_path_lengths_around_the_thresholds_equal_sequential(n):
    kin = GimbalKinematics()
    pans = np.linspace(0.0, 3 * np.pi, n)   # pan wraps three half turns
    j = np.column_stack([pans, 0.4 * np.sin(pans), np.cos(pans)])
    q = kin.forward(j)
    out = kin.inverse(q, near=[0.0, 0.0, 1.0])
    assert out.shape == (n, 3)
    if n >= 15:  # small steps: the path itself comes back
        np.testing.assert_allclose(out, j, atol=1e-12)
    if n <= 40:
        np.testing.assert_allclose(out, _sequential(kin, q, np.array([0.0, 0.0, 1.0])), atol=1e-12)


def test_empty_path_and_error_precedence():
    kin = GimbalKinematics(lower_rad=(-1.0, -1.0, -1.0), upper_rad=(1.0, 1.0, 1.0))
    assert kin.inverse(np.zeros((0, 4))).shape == (0, 3)
    far = kin.forward([0.0, 0.0, 3.0])[None] * np.ones((1, 1))          # roll 3 rad: outside +-1 rad
    ok = np.array([[1.0, 0.0, 0.0, 0.0]])
    for n in (5, 40, 9000):                 # short (plain floats), one block, two blocks
        for bad, pattern in (([0.0, 0, 0, 0], r"non-zero quaternion; got q\[%d\]"), ([np.nan, 0, 0, 0], r"finite; got q\[%d\]")):
            q = np.concatenate([far, np.repeat(ok, n - 2, axis=0), [bad]])
            with pytest.raises(ValueError, match=pattern % (n - 1)):   # the bad quaternion, not the unreachable one
                kin.inverse(q)
        q = np.concatenate([np.repeat(ok, n - 1, axis=0), far])
        with pytest.raises(UnreachableError) as info:
            kin.inverse(q)
        assert info.value.index == n - 1
    # huge and tiny components in one block only
    q = np.repeat(kin.forward([0.3, -0.2, 0.1])[None], 9000, axis=0)
    q[8500] *= 1e300
    q[10] *= 1e-170
    np.testing.assert_allclose(kin.inverse(q), np.repeat([[0.3, -0.2, 0.1]], 9000, axis=0), atol=1e-14)


def test_threads_solve_paths_concurrently():
    """The path solver's workspace is per thread: concurrent solves give the single-threaded answers."""
    import threading

    kin = GimbalKinematics()
    rng = np.random.default_rng(8)
    paths = [_random_smooth_path(rng, n_keys=4, samples_per_key=5000) for _ in range(4)]
    expected = [kin.inverse(p) for p in paths]
    got: dict[int, list] = {k: [] for k in range(4)}

    def work(k):
        for _ in range(5):
            got[k].append(kin.inverse(paths[k]))

    threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    for k in range(4):
        for out in got[k]:
            np.testing.assert_array_equal(out, expected[k])


@pytest.mark.parametrize("n", [41, 9001])
def test_an_exactly_singular_sample_inside_a_vector_stretch_keeps_pan(n):
    """A sample exactly at the pole (n1 = 0: only pan - roll defined) in the middle of a long path is solved
    by the pole rule (pan kept), not as a regular sample (which would split pan - roll in half)."""
    kin = GimbalKinematics()
    k = n // 2
    tilts = np.radians(90.0 - np.abs(np.linspace(-20.0, 20.0, n)))  # up to the pole and back, on branch A
    joints = np.column_stack([np.full(n, D(40)), tilts, np.full(n, D(5))])
    q = kin.forward(joints)
    h = math.sqrt(0.5)
    q[k] = rt.quat_multiply(rt.quat_from_axis_angle([0, 0, 1], D(35)), [h, 0.0, h, 0.0])  # w == y, x == -z exactly
    out = kin.inverse(q, near=joints[0])
    np.testing.assert_allclose(out[k], [D(40), np.pi / 2, D(5)], atol=1e-9)
    np.testing.assert_allclose(out, _sequential(kin, q, joints[0]), atol=1e-9)
