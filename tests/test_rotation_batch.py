"""slerp + IK of a batch (issue 16, target 2): the vector path solver (gimbalctl.ikpath) makes the sequential choices
across its shortcuts (the short-path threshold, wraps inside a stretch, the joint range from the total variation,
branch B stretches, the pole check from a lower bound), and the short-t slerp keeps its exact end points."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation as R
from scipy.spatial.transform import Slerp
from test_kinematics import assert_batch_is_sequential

from gimbalctl import ikpath
from gimbalctl import rotation as rt
from gimbalctl.kinematics import GimbalKinematics

D = math.radians


def bench_path(n):
    """The bench's path: pan 100 -> 250 deg (crosses 180), tilt -20 -> 55, roll 30 -> 120 (pan and roll wrap)."""
    kin = GimbalKinematics()
    near = np.radians([100.0, -20.0, 30.0])
    q0, q1 = kin.forward(near), kin.forward(np.radians([250.0, 55.0, 120.0]))
    return kin, rt.slerp(q0, q1, np.linspace(0.0, 1.0, n)), near, (q0, q1)


@pytest.mark.parametrize("n", [1, 2, ikpath.SMALL - 1, ikpath.SMALL, ikpath.SMALL + 1, ikpath.SMALL + 2, 30, 50,
                               100, 1000])
def test_the_bench_path_around_the_short_path_threshold_equals_sequential_and_scipy(n):
    kin, q, near, (q0, q1) = bench_path(n)
    out = assert_batch_is_sequential(kin, q, near, atol=1e-12)
    assert out is not None and out.shape == (n, 3)
    if n >= 20:
        assert np.max(np.abs(np.diff(out, axis=0))) < D(20)           # continuous through pan = 180 deg
    scipy = Slerp([0.0, 1.0], R.from_quat(np.stack((q0, q1)), scalar_first=True))(np.linspace(0, 1, n))
    assert np.max(rt.quat_angle(kin.forward(out), scipy.as_quat(scalar_first=True))) < 1e-14


@pytest.mark.parametrize("turns, n", [(3.0, 40), (5.0, 60), (-4.0, 45), (2.5, 300)])
def test_several_wraps_of_pan_and_roll_inside_one_stretch(turns, n):
    """Pan spinning several turns: each row wraps more than once in a stretch (the unwrap's general case)."""
    kin = GimbalKinematics(lower_rad=(-math.inf, -np.pi, -math.inf), upper_rad=(math.inf, np.pi, math.inf))
    s = np.linspace(0.0, 1.0, n)
    joints = np.column_stack([2 * np.pi * turns * s + 0.3, 0.5 * np.sin(3 * s), -2 * np.pi * turns * s + 1.0])
    out = assert_batch_is_sequential(kin, kin.forward(joints), joints[0], atol=1e-12)
    np.testing.assert_allclose(out, joints, atol=1e-12)


@pytest.mark.parametrize("margin_deg", [0.5, 5.0, 40.0])
def test_roll_limits_just_around_the_path_use_the_exact_range(margin_deg):
    """Roll limits a little outside the path's range: the total-variation bound cannot settle it for a roll that
    turns back, the exact range must (and a limit just inside the range makes the batch fail where the sequential
    solve does)."""
    n = 400
    s = np.linspace(0.0, 1.0, n)
    roll = D(60) * np.sin(2 * np.pi * 2 * s)                  # +-60 deg, back and forth
    joints = np.column_stack([D(30) * s, D(10) * np.cos(s), roll])
    q = GimbalKinematics().forward(joints)
    kin = GimbalKinematics(lower_rad=(-math.inf, -np.pi, -D(60 + margin_deg)), upper_rad=(math.inf, np.pi, D(60 + margin_deg)))
    np.testing.assert_allclose(assert_batch_is_sequential(kin, q, joints[0]), joints, atol=1e-12)
    tight = GimbalKinematics(lower_rad=(-math.inf, -np.pi, -D(59)), upper_rad=(math.inf, np.pi, D(59)))
    assert_batch_is_sequential(tight, q, joints[0])           # branch B or unreachable, as sequentially


def test_branch_b_stretches_with_wraps_equal_sequential():
    """Over the top: tilt past 90 deg on branch B, pan and roll wrapping on that branch."""
    kin = GimbalKinematics(lower_rad=(-math.inf, -D(200), -math.inf), upper_rad=(math.inf, D(200), math.inf))
    n = 500
    s = np.linspace(0.0, 1.0, n)
    joints = np.column_stack([D(170) + D(400) * s, D(100) + D(60) * s, D(-170) - D(300) * s])  # tilt 100..160
    q = GimbalKinematics().forward(joints)
    out = assert_batch_is_sequential(kin, q, joints[0], atol=1e-12)
    np.testing.assert_allclose(out, joints, atol=1e-10)


def test_samples_inside_a_wide_pole_band_equal_sequential():
    """pole_tol large enough that a stretch of samples counts as singular: the lower bound fails, the rows decide.
    (Weights unequal: with equal ones, keeping pan or keeping roll at a pole sample is an exact tie that rounding
    decides, so the batch and the sequential solve may pick different, equally near answers.)"""
    kin = GimbalKinematics(pole_tol=0.05, weights=(1.0, 1.0, 2.0))
    n = 300
    tilt = np.radians(90.0 - 10.0 * np.abs(np.linspace(-1.0, 1.0, n)))   # up to 90 deg and back
    joints = np.column_stack([np.full(n, D(40)), tilt, np.linspace(0.0, D(30), n)])
    assert_batch_is_sequential(kin, GimbalKinematics().forward(joints), joints[0])


path_kind = st.sampled_from(["slerp", "walk", "random"])


@settings(deadline=None, max_examples=60, derandomize=True)
@given(st.integers(1, 140), path_kind, st.integers(0, 2**31 - 1),
       st.sampled_from([(1.0, 1.0, 1.0), (2.0, 0.5, 1.0)]),
       st.sampled_from([((-math.inf, -np.pi, -np.pi), (math.inf, np.pi, np.pi)),
                        ((-D(400), -D(100), -D(170)), (D(400), D(100), D(170))),
                        ((-math.inf, -math.inf, -math.inf), (math.inf, math.inf, math.inf))]))
def test_property_batch_of_any_length_equals_sequential(n, kind, seed, weights, limits):
    rng = np.random.default_rng(seed)
    kin = GimbalKinematics(lower_rad=limits[0], upper_rad=limits[1], weights=weights)
    if kind == "slerp":
        keys = R.random(2, random_state=seed).as_quat(scalar_first=True)
        q = rt.slerp(keys[0], keys[1], np.linspace(0.0, 1.0, n))
    elif kind == "walk":
        steps = rt.quat_from_axis_angle(rng.normal(size=(n, 3)), rng.uniform(0.0, 0.3, n))
        q = [steps[0]]
        for s in steps[1:]:
            q.append(rt.quat_multiply(s, q[-1]))
        q = np.array(q)
    else:
        q = R.random(n, random_state=seed).as_quat(scalar_first=True)
    near = np.clip(rng.uniform(-3.0, 3.0, 3), kin.lower_rad, kin.upper_rad)
    assert_batch_is_sequential(kin, q, near)


@pytest.mark.parametrize("n", [5, 64, 65, 300])
def test_slerp_array_t_keeps_exact_end_points_anywhere(n):
    a = rt.quat_normalize([0.9, 0.1, -0.3, 0.2])
    b = rt.quat_normalize([-0.2, 0.7, 0.1, 0.4])
    t = np.random.default_rng(n).uniform(-0.2, 1.2, n)
    t[[0, n // 2]] = 0.0
    t[[n - 1, 1]] = 1.0
    out = rt.slerp(a, b, t)
    for i in (0, n // 2):
        np.testing.assert_array_equal(out[i], a)
    for i in (n - 1, 1):
        np.testing.assert_array_equal(out[i], -b)                 # the short arc ends at -b
    general = rt.slerp(np.broadcast_to(a, (n, 4)), np.broadcast_to(b, (n, 4)), t)  # the per-element path
    np.testing.assert_allclose(out, general, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, atol=1e-15)


def test_scalar_ik_shortcut_agrees_with_both_branch_candidates():
    """The scalar IK returns branch A without building branch B when B's lower bound already loses: the answer is
    the one of comparing both candidates (checked on random rotations against the nearest of all turn copies)."""
    kin = GimbalKinematics(lower_rad=(-math.inf,) * 3, upper_rad=(math.inf,) * 3)
    rng = np.random.default_rng(3)
    for q in R.random(300, random_state=5).as_quat(scalar_first=True):
        near = rng.uniform(-3.0, 3.0, 3)
        j = kin.inverse(q, near=near)
        a = kin.inverse(q)
        best = None
        for base in (a, kin.other_branch(a)):
            c = base + 2 * np.pi * np.round((near - base) / (2 * np.pi))
            cost = float(np.sum((c - near) ** 2))
            best = cost if best is None else min(best, cost)
        assert best is not None and float(np.sum((j - near) ** 2)) <= best + 1e-9
        assert rt.quat_angle(kin.forward(j), q) < 1e-12
