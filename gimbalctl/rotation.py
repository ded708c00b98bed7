"""Vectorised quaternion maths for gimbalctl (pure numpy, no I/O). All angles are radians.

* Quaternions are **scalar-first** ``(w, x, y, z)``, shape ``(..., 4)``; **Hamilton** product; **active**
  rotations (``quat_rotate(q, v)`` turns ``v``) in right-handed frames; ``q`` and ``-q`` are the same rotation.
* Every public function validates its quaternions (:func:`validate_quat`): a wrong shape, a NaN/inf component or
  a zero quaternion raises ``ValueError`` naming the argument, the index of the first bad element and its value.
  Functions of a *rotation* (``quat_rotate``, ``quat_to_matrix``, ``quat_to_transform``, ``quat_to_axis_angle``,
  ``quat_to_euler``, ``quat_angle``, ``slerp``) normalise their input first (any non-zero quaternion is
  accepted); ``quat_multiply`` and ``quat_conjugate`` are plain algebra. ``matrix_to_quat``,
  ``quat_from_axis_angle``, ``euler_to_quat`` and ``slerp`` return unit quaternions.
* Euler sequences are scipy's: three letters of ``xyz``, all upper case (intrinsic) or all lower case
  (extrinsic), no two consecutive equal (24 conventions); ``euler_to_quat([a, b, c], "ZYX")`` is Rz(a) Ry(b)
  Rx(c), the gimbal chain. Ranges as scipy: first and third angle in [-pi, pi), middle in [-pi/2, pi/2]
  (Tait-Bryan) or [0, pi] (proper Euler). ``quat_to_euler`` is scipy's direct method (Bernardes & Viollet,
  PLoS ONE 17(11): e0276302, 2022), accurate up to the singular configurations; exactly at them (middle angle
  within 1e-12 rad) the third angle is 0, without a warning.
"""

from __future__ import annotations

import math
import re
from typing import TYPE_CHECKING, NoReturn

import numpy as np
import numpy.typing as npt

__all__ = ["validate_quat", "unit_quat", "NORM_TOLERANCE", "quat_canonical", "quat_multiply", "quat_conjugate",
           "quat_normalize", "quat_rotate", "quat_to_matrix", "quat_to_transform", "matrix_to_quat",
           "quat_from_axis_angle", "quat_to_axis_angle", "quat_log", "quat_exp", "quat_to_rotvec",
           "quat_from_rotvec", "angular_velocity", "euler_to_quat", "quat_to_euler", "quat_angle", "slerp",
           "IDENTITY"]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])
"""The identity rotation as a scalar-first quaternion ``(w, x, y, z)``."""

# Middle Euler angle within this distance (rad) of 0 / pi counts as exactly singular.
_EULER_SINGULAR_EPS = 1e-12
# Below this quaternion-space angle (rad) slerp falls back to normalised lerp.
_SLERP_LERP_EPS = 1e-9
# Samples per block in long vectorised loops (keeps temporaries in the CPU cache).
_BLOCK = 8192
# Squared norms below this are rescaled before normalising (their squares are near the subnormals).
_TINY_NORM2 = 1e-250
#: Quaternions whose norm differs from 1 by at most this are normalised without a warning
#: (:func:`unit_quat`: trajectory files, plan(), Gimbal.move_to, the CLI and every protocol edge).
NORM_TOLERANCE = 1e-3


# -- validation helpers ------------------------------------------------------------------------

def _as_float_array(a: npt.ArrayLike, name: str) -> FloatArray:
    try:
        arr = np.asarray(a, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be an array of real numbers; got {a!r}") from exc
    return arr


def _fmt_index(shape: tuple[int, ...], flat_index: int) -> str:
    if not shape:
        return ""
    idx = np.unravel_index(flat_index, shape)
    return "[" + ", ".join(str(int(i)) for i in idx) + "]"


def _first_bad(mask: BoolArray | np.bool_) -> int:
    return int(np.flatnonzero(mask.reshape(-1))[0])


def validate_quat(q: npt.ArrayLike, name: str = "q") -> FloatArray:
    """Return ``q`` as a float ndarray of shape ``(..., 4)`` (scalar-first ``(w, x, y, z)``).

    Raises ``ValueError`` naming ``name``, the index of the first offending quaternion and its value
    if the shape is not ``(..., 4)``, a component is NaN or infinite, or a quaternion is zero. Does
    NOT require unit norm (use :func:`quat_normalize` for that).
    """
    return _validate(q, name)[0]


def _validate(q: npt.ArrayLike, name: str) -> tuple[FloatArray, FloatArray]:
    """validate_quat, also returning the squared norms."""
    arr = _as_float_array(q, name)
    if arr.ndim == 0 or arr.shape[-1] != 4:
        raise ValueError(
            f"{name} must be a quaternion array of shape (..., 4) scalar-first (w, x, y, z); "
            f"got shape {arr.shape}"
        )
    norm2: FloatArray = np.einsum("...i,...i->...", arr, arr)
    if np.isfinite(norm2).all() and (norm2 > 0.0).all():
        return arr, norm2  # fast path: NaN and inf would have propagated into norm2
    if not np.isfinite(arr).all():
        _raise_first_nonfinite(arr, name)
    zero = ~(arr != 0.0).any(axis=-1)     # not ~(norm2 > 0): tiny components square to 0
    if zero.any():
        i = _first_bad(zero)
        bad = arr.reshape(-1, 4)[i]
        raise ValueError(
            f"{name} must be a non-zero quaternion; got {name}{_fmt_index(arr.shape[:-1], i)} = "
            f"{bad.tolist()} (norm 0)"
        )
    return arr, norm2  # finite components whose squares overflow


def _unit(q: npt.ArrayLike, name: str, copy: bool = False) -> FloatArray:
    """Validated unit quaternions. Quaternions already unit to rounding (|norm^2 - 1| <= 1e-15) are
    passed through bit for bit (so ``slerp(q0, q1, 0) == q0`` exactly for unit ``q0``); the others are
    divided by their norm. Without ``copy`` the input array itself may be returned."""
    arr, norm2 = _validate(q, name)
    near_unit = np.abs(norm2 - 1.0) <= 1e-15
    if near_unit.all():
        return arr.copy() if copy else arr
    if not (np.isfinite(norm2) & (norm2 >= _TINY_NORM2)).all():
        # huge or tiny (but finite, non-zero) components: scale first, so the squares neither
        # overflow nor lose precision in the subnormal range
        arr = arr / np.max(np.abs(arr), axis=-1, keepdims=True)
        norm2 = np.einsum("...i,...i->...", arr, arr)
        near_unit = np.zeros(norm2.shape, dtype=bool)
    scale = np.where(near_unit, 1.0, 1.0 / np.sqrt(norm2))
    return arr * scale[..., None]


def unit_quat(q: npt.ArrayLike, what: str, *, stacklevel: int = 2, shown: object = None) -> FloatArray:
    """One quaternion ``q`` (4,) scalar-first (w, x, y, z), normalised to unit norm: the one norm rule.

    ``what`` names it in messages. ValueError for a wrong shape, NaN/inf or zero (via
    :func:`validate_quat`); any non-zero finite size is accepted (huge and tiny ones are rescaled
    first). A ``UserWarning`` naming ``what`` and the norm is issued when the norm is further than
    :data:`NORM_TOLERANCE` from 1. ``shown``: the value as the user wrote it, for the message.
    """
    import warnings

    arr = validate_quat(q, name=what)
    if arr.shape != (4,):
        raise ValueError(f"{what} must be one quaternion, shape (4,) scalar-first (w, x, y, z); "
                         f"got shape {arr.shape}")
    scale = float(np.max(np.abs(arr)))
    u = arr / scale
    n = float(np.sqrt(u @ u))            # in [1, 2]: no overflow, no underflow
    norm = scale * n
    if abs(norm - 1.0) > NORM_TOLERANCE:
        norm_text = f"{norm:.6g}" if math.isfinite(norm) else f"{scale:.6g} x {n:.6g}"
        warnings.warn(f"{what} = {arr.tolist() if shown is None else shown!r} has norm {norm_text}, not "
                      f"within {NORM_TOLERANCE:g} of 1; normalised", UserWarning, stacklevel=stacklevel + 1)
    return u / n


def _validate_vectors(v: npt.ArrayLike, name: str, size: int = 3) -> FloatArray:
    arr = _as_float_array(v, name)
    if arr.ndim == 0 or arr.shape[-1] != size:
        raise ValueError(f"{name} must have shape (..., {size}); got shape {arr.shape}")
    if not np.isfinite(arr).all():
        _raise_first_nonfinite(arr, name)
    return arr


def _raise_first_nonfinite(arr: FloatArray, name: str, item_ndim: int = 1) -> NoReturn:
    """ValueError naming ``name``, the index and the value of the first item with a NaN/inf; an item
    is an element (``item_ndim`` 0), a row of the last axis (1: vectors, quaternions) or a matrix of
    the last two axes (2)."""
    batch = arr.shape[: arr.ndim - item_ndim]
    item = arr.shape[arr.ndim - item_ndim:]
    axes = tuple(range(arr.ndim - item_ndim, arr.ndim))
    i = _first_bad(~np.isfinite(arr).all(axis=axes))
    raise ValueError(
        f"{name} must be finite; got {name}{_fmt_index(batch, i)} = {arr.reshape((-1,) + item)[i].tolist()}"
    )


def _validate_finite(a: npt.ArrayLike, name: str) -> FloatArray:
    arr = _as_float_array(a, name)
    if not math.isfinite(np.add.reduce(arr, axis=None)) and not np.isfinite(arr).all():  # finite sum: all finite
        _raise_first_nonfinite(arr, name, item_ndim=0)
    return arr


# -- basic algebra -----------------------------------------------------------------------------

def quat_canonical(q: npt.ArrayLike) -> FloatArray:
    """Return the unit quaternion of the same rotation in the canonical hemisphere.

    Input and output are scalar-first ``(w, x, y, z)``, shape ``(..., 4)``; the input is normalised.
    Canonical means ``w > 0``, or ``w == 0`` and the first non-zero of ``x, y, z`` positive (the same
    rule as scipy's ``canonical=True``).
    """
    u = _unit(q, "q")
    w = u[..., 0]
    flip = (w < 0) | ((w == 0) & (_tie_sign(u[..., 1], u[..., 2], u[..., 3]) < 0))
    return np.where(flip[..., None], -u, u)


def _tie_sign(x: npt.ArrayLike, y: npt.ArrayLike, z: npt.ArrayLike) -> FloatArray:
    """+1 or -1 making the first non-zero of (x, y, z) positive (+1 when all are zero): the canonical
    sign of quaternions with w == 0 (shared with the kinematics' sign canonicalisation)."""
    x, y, z = np.asarray(x), np.asarray(y), np.asarray(z)
    return np.where(x != 0, np.sign(x), np.where(y != 0, np.sign(y), np.where(z != 0, np.sign(z), 1.0)))


def quat_multiply(p: npt.ArrayLike, q: npt.ArrayLike) -> FloatArray:
    """Hamilton product ``p * q`` of scalar-first ``(w, x, y, z)`` quaternions, broadcasting.

    As rotations, ``quat_multiply(p, q)`` applies ``q`` first, then ``p`` (matrix ``R(p) @ R(q)``).
    Not commutative. Inputs are not normalised (plain quaternion algebra).
    """
    return _mul_raw(validate_quat(p, "p"), validate_quat(q, "q"))


def _mul_raw(p: FloatArray, q: FloatArray) -> FloatArray:
    """Unchecked core of :func:`quat_multiply` (float arrays ``(..., 4)``, broadcasting)."""
    pw, px, py, pz = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qw, qx, qy, qz = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack((pw * qw - px * qx - py * qy - pz * qz, pw * qx + px * qw + py * qz - pz * qy,
                     pw * qy - px * qz + py * qw + pz * qx, pw * qz + px * qy - py * qx + pz * qw), axis=-1)


def quat_conjugate(q: npt.ArrayLike) -> FloatArray:
    """Conjugate ``(w, -x, -y, -z)`` of scalar-first quaternions ``(..., 4)``; the inverse rotation
    for unit quaternions. Not normalised."""
    q = validate_quat(q, "q")
    out: FloatArray = q * np.array([1.0, -1.0, -1.0, -1.0])
    return out


def quat_normalize(q: npt.ArrayLike) -> FloatArray:
    """Unit quaternion(s) ``q / |q|`` (scalar-first ``(w, x, y, z)``, shape ``(..., 4)``); the sign is
    kept; quaternions already unit to rounding are returned unchanged. Raises ``ValueError`` for
    zero, NaN or infinite input."""
    return _unit(q, "q", copy=True)


def quat_rotate(q: npt.ArrayLike, v: npt.ArrayLike) -> FloatArray:
    """Rotate vectors ``v`` (``(..., 3)``) by the rotations ``q`` (scalar-first ``(w, x, y, z)``,
    ``(..., 4)``): ``q v q*``, i.e. ``quat_to_matrix(q) @ v``. Broadcasts; ``q`` is normalised."""
    u = _unit(q, "q")
    v = _validate_vectors(v, "v")
    w = u[..., :1]
    r = u[..., 1:]
    t = 2.0 * np.cross(r, v)
    return v + w * t + np.cross(r, t)


def quat_to_matrix(q: npt.ArrayLike) -> FloatArray:
    """Rotation matrices ``(..., 3, 3)`` of scalar-first quaternions ``(w, x, y, z)`` ``(..., 4)``.

    ``q`` is normalised first; ``q`` and ``-q`` give the same matrix. Active rotation:
    ``quat_to_matrix(q) @ v == quat_rotate(q, v)``.
    """
    u = _unit(q, "q")
    w, x, y, z = u[..., 0], u[..., 1], u[..., 2], u[..., 3]
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    m = np.empty(u.shape[:-1] + (3, 3))
    m[..., 0, 0] = 1.0 - 2.0 * (yy + zz)
    m[..., 0, 1] = 2.0 * (xy - wz)
    m[..., 0, 2] = 2.0 * (xz + wy)
    m[..., 1, 0] = 2.0 * (xy + wz)
    m[..., 1, 1] = 1.0 - 2.0 * (xx + zz)
    m[..., 1, 2] = 2.0 * (yz - wx)
    m[..., 2, 0] = 2.0 * (xz - wy)
    m[..., 2, 1] = 2.0 * (yz + wx)
    m[..., 2, 2] = 1.0 - 2.0 * (xx + yy)
    return m


def quat_to_transform(q: npt.ArrayLike, translation: npt.ArrayLike | None = None) -> FloatArray:
    """Homogeneous transforms ``(..., 4, 4)`` with the rotation of scalar-first quaternions ``q``
    ``(w, x, y, z)`` (normalised) and an optional ``translation`` ``(..., 3)`` (default zero)."""
    rot = quat_to_matrix(q)
    if translation is None:
        shape = rot.shape[:-2]
        trans = np.zeros(shape + (3,))
    else:
        trans = _validate_vectors(translation, "translation")
        shape = np.broadcast_shapes(rot.shape[:-2], trans.shape[:-1])
        rot = np.broadcast_to(rot, shape + (3, 3))
        trans = np.broadcast_to(trans, shape + (3,))
    t = np.zeros(shape + (4, 4))
    t[..., :3, :3] = rot
    t[..., :3, 3] = trans
    t[..., 3, 3] = 1.0
    return t


def matrix_to_quat(m: npt.ArrayLike) -> FloatArray:
    """Unit scalar-first quaternions ``(w, x, y, z)`` ``(..., 4)`` of rotation matrices ``(..., 3, 3)``.

    Shepperd's method (largest component first: full precision for every rotation, 180-degree turns
    included); canonical hemisphere (:func:`quat_canonical`); a slightly non-orthogonal matrix gives a
    nearby rotation. ``ValueError`` for a wrong shape, non-finite entries or a matrix not close to a
    rotation (det <= 0 or far from orthogonal).
    """
    m = _as_float_array(m, "m")
    if m.ndim < 2 or m.shape[-2:] != (3, 3):
        raise ValueError(f"m must be rotation matrices of shape (..., 3, 3); got shape {m.shape}")
    if not np.isfinite(m).all():
        _raise_first_nonfinite(m, "m", item_ndim=2)
    # orthogonality / handedness check (loose: accept rounding noise of composed matrices)
    mtm = np.einsum("...ji,...jk->...ik", m, m)
    orth_err = np.abs(mtm - np.eye(3)).max(axis=(-2, -1))
    det = np.linalg.det(m) if m.size else np.ones(m.shape[:-2])
    bad = (orth_err > 1e-3) | (det <= 0)
    if np.any(bad):
        i = _first_bad(np.asarray(bad))
        raise ValueError(
            f"m must be a rotation matrix (orthogonal, det +1); got m{_fmt_index(m.shape[:-2], i)} "
            f"= {m.reshape(-1, 3, 3)[i].tolist()} (det {np.reshape(det, -1)[i]:.6g}, "
            f"|M^T M - I| {np.reshape(orth_err, -1)[i]:.3g})"
        )
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    tr = m00 + m11 + m22
    # 4*w^2 = 1 + tr, 4*x^2 = 1 + m00 - m11 - m22, ...
    cand = np.stack((tr, m00, m11, m22), axis=-1)
    choice = np.argmax(cand, axis=-1)
    q = np.empty(m.shape[:-2] + (4,))
    # case w largest
    s = np.sqrt(np.maximum(1.0 + tr, 0.0)) * 2.0  # 4w
    with np.errstate(divide="ignore", invalid="ignore"):
        qw = np.stack((0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s), axis=-1)
        s = np.sqrt(np.maximum(1.0 + m00 - m11 - m22, 0.0)) * 2.0  # 4x
        qx = np.stack(((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s), axis=-1)
        s = np.sqrt(np.maximum(1.0 - m00 + m11 - m22, 0.0)) * 2.0  # 4y
        qy = np.stack(((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s), axis=-1)
        s = np.sqrt(np.maximum(1.0 - m00 - m11 + m22, 0.0)) * 2.0  # 4z
        qz = np.stack(((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s), axis=-1)
    c = choice[..., None]
    q = np.where(c == 0, qw, np.where(c == 1, qx, np.where(c == 2, qy, qz)))
    return quat_canonical(q)


# -- axis-angle --------------------------------------------------------------------------------

def quat_from_axis_angle(axis: npt.ArrayLike, angle: npt.ArrayLike) -> FloatArray:
    """Unit scalar-first quaternions ``(w, x, y, z)`` for rotations by ``angle`` (rad, ``(...)``)
    about ``axis`` (``(..., 3)``, normalised here; must be non-zero). Broadcasts."""
    axis = _validate_vectors(axis, "axis")
    angle = _validate_finite(angle, "angle")
    n = np.linalg.norm(axis, axis=-1)
    if np.any(n == 0):
        i = _first_bad(np.asarray(n == 0))
        raise ValueError(f"axis must be non-zero; got axis{_fmt_index(np.shape(n), i)} = [0, 0, 0]")
    unit_axis = axis / n[..., None]
    half = 0.5 * angle
    s = np.sin(half)[..., None]
    w = np.cos(half)[..., None]
    shape = np.broadcast_shapes(unit_axis.shape[:-1], np.shape(angle))
    return np.concatenate(
        (np.broadcast_to(w, shape + (1,)), np.broadcast_to(s * unit_axis, shape + (3,))), axis=-1
    )


def quat_to_axis_angle(q: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Axis ``(..., 3)`` (unit) and angle ``(...)`` in [0, pi] of scalar-first quaternions
    ``(w, x, y, z)`` (normalised first; ``q`` and ``-q`` give the same result). For the identity the
    axis is ``(1, 0, 0)``. The angle is ``2 atan2(|v|, |w|)``, accurate near 0 and near pi."""
    u = _unit(q, "q")
    w = u[..., 0]
    v = u[..., 1:]
    sgn = np.where(w < 0, -1.0, 1.0)
    v = v * sgn[..., None]
    vn = np.linalg.norm(v, axis=-1)
    angle = 2.0 * np.arctan2(vn, np.abs(w))
    safe = vn > 0
    denom = np.where(safe, vn, 1.0)
    axis = np.where(safe[..., None], v / denom[..., None], np.array([1.0, 0.0, 0.0]))
    return axis, angle


# -- logarithm / exponential, rotation vectors -------------------------------------------------

def quat_log(q: npt.ArrayLike) -> FloatArray:
    """Logarithm of unit quaternions: the pure-vector part ``v`` (``(..., 3)``) with
    ``q = exp(v) = (cos|v|, sin|v| v / |v|)``.

    ``q`` is scalar-first ``(w, x, y, z)``, ``(..., 4)``, normalised first. ``|v| = atan2(|(x, y, z)|, w)`` in
    [0, pi] (accurate near 0 and pi), so ``log(-q) != log(q)``; for ``w >= 0``, ``2 v`` is the rotation
    vector. ``log(identity) = 0``; ``log((-1, 0, 0, 0)) = (pi, 0, 0)``. Inverse of :func:`quat_exp`.
    """
    return _log_raw(_unit(q, "q"))


def _log_raw(u: FloatArray) -> FloatArray:
    """Unchecked core of :func:`quat_log` for unit float quaternions ``(..., 4)``."""
    v = u[..., 1:]
    w = u[..., 0]
    n = np.sqrt(np.einsum("...i,...i->...", v, v))
    ang = np.arctan2(n, w)
    pos = n > 0
    scale = np.where(pos, ang / np.where(pos, n, 1.0), 0.0)
    out = v * scale[..., None]
    if not pos.all():  # v == 0: identity (0) or -identity (pi about x)
        out = np.where(pos[..., None] | (w[..., None] > 0), out, np.array([np.pi, 0.0, 0.0]))
    return out


def quat_exp(v: npt.ArrayLike) -> FloatArray:
    """Exponential of pure-vector quaternions ``v`` (``(..., 3)``): the unit scalar-first quaternion
    ``(cos|v|, sin|v| v / |v|)`` ``(w, x, y, z)``, ``(..., 4)``; ``exp(0)`` is the identity. It is the
    rotation by ``2 |v|`` about ``v``. Inverse of :func:`quat_log` (for ``|v| <= pi``)."""
    return _exp_raw(_validate_vectors(v, "v"))


def _exp_raw(v: FloatArray) -> FloatArray:
    """Unchecked core of :func:`quat_exp` for finite float vectors ``(..., 3)``."""
    n = np.sqrt(np.einsum("...i,...i->...", v, v))
    pos = n > 0
    s = np.where(pos, np.sin(n) / np.where(pos, n, 1.0), 1.0)  # sin(n)/n is exact to rounding down to 0
    return np.concatenate((np.cos(n)[..., None], v * s[..., None]), axis=-1)


def quat_to_rotvec(q: npt.ArrayLike) -> FloatArray:
    """Rotation vectors ``(..., 3)`` (axis times angle, angle in [0, pi], rad) of scalar-first quaternions
    ``(w, x, y, z)`` ``(..., 4)`` (normalised first; ``q`` and ``-q`` give the same result, except at
    exactly 180 degrees where ``w == 0`` and the sign of ``(x, y, z)`` is kept). Same as scipy's
    ``as_rotvec``; accurate for tiny and for 180-degree rotations."""
    u = _unit(q, "q")
    sgn = np.where(u[..., 0] < 0, -1.0, 1.0)
    return 2.0 * _log_raw(u * sgn[..., None])


def quat_from_rotvec(rotvec: npt.ArrayLike) -> FloatArray:
    """Unit scalar-first quaternions ``(w, x, y, z)`` ``(..., 4)`` of rotation vectors ``(..., 3)`` (axis
    times angle, rad; any length): ``(cos(a/2), sin(a/2) axis)`` with ``a = |rotvec|``, as scipy's
    ``from_rotvec`` (``w < 0`` for angles past pi)."""
    return _exp_raw(0.5 * _validate_vectors(rotvec, "rotvec"))


# -- Euler angles ------------------------------------------------------------------------------

_SEQ_RE_INTRINSIC = re.compile(r"^[XYZ]{3}$")
_SEQ_RE_EXTRINSIC = re.compile(r"^[xyz]{3}$")


def _parse_seq(seq: object) -> tuple[list[int], bool]:
    if not isinstance(seq, str) or len(seq) != 3:
        raise ValueError(
            f"seq must be 3 axis letters, all from 'XYZ' (intrinsic) or all from 'xyz' (extrinsic); "
            f"got {seq!r}"
        )
    intrinsic = bool(_SEQ_RE_INTRINSIC.match(seq))
    extrinsic = bool(_SEQ_RE_EXTRINSIC.match(seq))
    if not (intrinsic or extrinsic):
        raise ValueError(
            f"seq must be 3 axis letters, all from 'XYZ' (intrinsic) or all from 'xyz' (extrinsic), "
            f"not mixed; got {seq!r}"
        )
    if seq[0] == seq[1] or seq[1] == seq[2]:
        raise ValueError(f"seq must not repeat an axis in consecutive positions; got {seq!r}")
    return ["xyz".index(ch) for ch in seq.lower()], intrinsic


def _elementary(axis: int, angle: FloatArray) -> FloatArray:
    q = np.zeros(np.shape(angle) + (4,))
    half = 0.5 * angle
    q[..., 0] = np.cos(half)
    q[..., 1 + axis] = np.sin(half)
    return q


def euler_to_quat(angles: npt.ArrayLike, seq: str) -> FloatArray:
    """Unit scalar-first quaternions ``(w, x, y, z)`` ``(..., 4)`` from Euler angles ``(..., 3)`` (rad).

    ``seq`` as in scipy: upper case intrinsic (``"ZYX"`` -> Rz(a0) Ry(a1) Rx(a2), the gimbal chain
    R = Rz(pan) Ry(tilt) Rx(roll)), lower case extrinsic (``"xyz"`` -> Rz(a2) Ry(a1) Rx(a0)).
    """
    axes, intrinsic = _parse_seq(seq)
    a = _validate_vectors(angles, "angles")
    q0 = _elementary(axes[0], a[..., 0])
    q1 = _elementary(axes[1], a[..., 1])
    q2 = _elementary(axes[2], a[..., 2])
    if intrinsic:
        q = _mul_raw(_mul_raw(q0, q1), q2)
    else:
        q = _mul_raw(q2, _mul_raw(q1, q0))
    return q


def _wrap_pi(a: FloatArray) -> FloatArray:
    """Wrap angles to [-pi, pi) like scipy."""
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def quat_to_euler(q: npt.ArrayLike, seq: str) -> FloatArray:
    """Euler angles ``(..., 3)`` (rad) of scalar-first quaternions ``(w, x, y, z)`` ``(..., 4)``.

    ``q`` is normalised first. ``seq`` and the angle ranges follow scipy's ``as_euler`` (see the module
    docstring): first/third angle in [-pi, pi), middle in [-pi/2, pi/2] (Tait-Bryan) or [0, pi]
    (proper Euler). Direct Bernardes-Viollet method (no matrix, no asin), accurate up to the
    singular configurations; exactly at them the third angle is 0 (no warning is issued).
    """
    axes, intrinsic = _parse_seq(seq)
    u = _unit(q, "q")
    extrinsic = not intrinsic
    if intrinsic:
        axes = axes[::-1]
    i, j, k = axes
    symmetric = i == k
    if symmetric:
        k = 3 - i - j
    sign = float((i - j) * (j - k) * (k - i) // 2)
    qw = u[..., 0]
    qi, qj, qk = u[..., 1 + i], u[..., 1 + j], u[..., 1 + k]
    if symmetric:
        a, b, c, d = qw, qi, qj, qk * sign
    else:
        a = qw - qj
        b = qi + qk * sign
        c = qj + qw
        d = qk * sign - qi
    middle = 2.0 * np.arctan2(np.hypot(c, d), np.hypot(a, b))
    half_sum = np.arctan2(b, a)
    half_diff = np.arctan2(d, c)
    case1 = np.abs(middle) <= _EULER_SINGULAR_EPS
    case2 = np.abs(middle - np.pi) <= _EULER_SINGULAR_EPS
    singular = case1 | case2
    first = half_sum - half_diff
    third = half_sum + half_diff
    if singular.any():
        degenerate = np.where(case1, 2.0 * half_sum, 2.0 * half_diff * (-1.0 if extrinsic else 1.0))
        if extrinsic:
            first = np.where(singular, degenerate, first)
            third = np.where(singular, 0.0, third)
        else:
            # positions are reversed below: "third" here becomes angle 0 of the result
            third = np.where(singular, degenerate, third)
            first = np.where(singular, 0.0, first)
    if not symmetric:
        third = third * sign
        middle = middle - 0.5 * np.pi
    if extrinsic:
        out = np.stack((first, middle, third), axis=-1)
    else:
        out = np.stack((third, middle, first), axis=-1)
    return _wrap_pi(out)


def angular_velocity(q: npt.ArrayLike, qdot: npt.ArrayLike) -> FloatArray:
    """World-frame angular velocities ``omega`` (``(..., 3)``, rad per unit of the parameter) of a
    rotation path at ``q`` with derivative ``qdot`` (both scalar-first ``(w, x, y, z)``, ``(..., 4)``,
    broadcast): ``omega = 2 vec(qdot q*)``, i.e. ``dR/dt = [omega]x R``. ``q`` must be unit (it is
    validated, not normalised: a non-unit ``q`` would scale the result); ``qdot`` may be zero (at rest);
    a component of ``qdot`` along ``q`` (a change of norm) only reaches the dropped scalar part."""
    u = validate_quat(q, "q")
    d = _validate_vectors(qdot, "qdot", size=4)
    return 2.0 * _mul_raw(d, u * np.array([1.0, -1.0, -1.0, -1.0]))[..., 1:]


# -- distances and interpolation ---------------------------------------------------------------

def quat_angle(p: npt.ArrayLike, q: npt.ArrayLike) -> FloatArray:
    """Geodesic angle (rad, in [0, pi]) between the rotations of scalar-first quaternions ``p`` and
    ``q`` (``(..., 4)``, broadcast, normalised first); ``q`` and ``-q`` are the same rotation.
    Computed as ``4 atan2(min|p -+ q|, max|p -+ q|)``, accurate for tiny and for 180-degree angles."""
    p = _unit(p, "p")
    q = _unit(q, "q")
    dm = np.linalg.norm(p - q, axis=-1)
    dp = np.linalg.norm(p + q, axis=-1)
    # |p - q| = 2 sin(phi / 2), |p + q| = 2 cos(phi / 2) with phi the quaternion-space angle, which is
    # half the rotation angle
    out: FloatArray = 4.0 * np.arctan2(np.minimum(dm, dp), np.maximum(dm, dp))
    return out


def slerp(q0: npt.ArrayLike, q1: npt.ArrayLike, t: npt.ArrayLike, shortest: bool = True, *,
          assume_valid: bool = False) -> FloatArray:
    """Spherical linear interpolation from ``q0`` (t = 0) to ``q1`` (t = 1).

    ``q0``, ``q1``: scalar-first ``(w, x, y, z)``, ``(4,)`` or ``(..., 4)`` (normalised first). ``t``: scalar or
    array; it gets a trailing axis and broadcasts against the batch shape of ``q0``/``q1``: ``q0, q1 (4,)``
    with ``t (N,)`` gives ``(N, 4)``, ``q0, q1 (N, 4)`` with ``t (N,)`` is pairwise. ``t`` outside [0, 1]
    extrapolates along the great circle. Unit quaternions out, at a constant angular rate in t.

    ``shortest=True`` takes the short arc (``-q1`` if ``q0 . q1 < 0``; t = 1 then returns ``-q1``);
    ``shortest=False`` keeps the given hemisphere (may turn by more than 180 degrees). Exact at t = 0 and
    t = 1; normalised lerp for quaternions closer than 1e-9 rad.

    ``assume_valid=True`` skips validation and normalisation (hot loops on checked data): the caller
    guarantees float ndarrays, finite unit quaternions and finite ``t`` that broadcast (else undefined).
    """
    if assume_valid:
        if TYPE_CHECKING:  # the caller's guarantee, for the type checker only (no work at run time)
            assert isinstance(q0, np.ndarray) and isinstance(q1, np.ndarray) and isinstance(t, np.ndarray | float)
        a, b, fa, fb = q0, q1, None, None
    else:
        a, fa = _unit1(q0, "q0")
        b, fb = _unit1(q1, "q1")
        if type(t) is not float or not math.isfinite(t):
            t = _validate_finite(t, "t")
        if fa is None or fb is None:
            try:
                np.broadcast_shapes(np.shape(t), a.shape[:-1], b.shape[:-1])
            except ValueError:
                raise ValueError(f"t of shape {np.shape(t)} does not broadcast against the batch shapes of q0 "
                                 f"{a.shape[:-1]} and q1 {b.shape[:-1]} (give t shape (N, 1) to evaluate every "
                                 "pair at N times)") from None
    if a.ndim == 1 and b.ndim == 1:
        out1 = _slerp_pair(a.tolist() if fa is None else fa, b.tolist() if fb is None else fb, t, shortest)
        if out1 is not None:
            return out1
    t = np.asarray(t, dtype=float)
    dot = np.einsum("...i,...i->...", a, b)
    if shortest:
        flip = dot < 0
        if np.any(flip):
            b = np.where(flip[..., None], -b, b)
            dot = np.abs(dot)
    # quaternion-space angle between a and b, accurate for small and large values (the norms as
    # sqrt(einsum): 2-4x faster than np.linalg.norm on (N, 4), which matters in the planner's loops)
    dba = b - a
    dm = np.sqrt(np.einsum("...i,...i->...", dba, dba))
    np.add(b, a, out=dba)
    dp = np.sqrt(np.einsum("...i,...i->...", dba, dba))
    theta = 2.0 * np.arctan2(dm, dp)
    tt = t[..., None]
    small = theta < _SLERP_LERP_EPS
    antipodal = theta > np.pi - _SLERP_LERP_EPS  # only possible with shortest=False
    regular = ~(small | antipodal)
    th = theta[..., None]
    if np.all(regular):
        s = np.sin(th)
        res: FloatArray = (np.sin((1.0 - tt) * th) / s) * a + (np.sin(tt * th) / s) * b
        return res
    # general path with per-element cases
    safe_th = np.where(regular[..., None], th, 1.0)
    s = np.sin(safe_th)
    out = (np.sin((1.0 - tt) * safe_th) / s) * a + (np.sin(tt * safe_th) / s) * b
    if np.any(small):
        lerp = (1.0 - tt) * a + tt * b
        lerp = lerp / np.linalg.norm(lerp, axis=-1, keepdims=True)
        out = np.where(small[..., None], lerp, out)
    if np.any(antipodal):
        # great circle through a perpendicular quaternion, half turn in q-space per t
        perp = np.stack((-a[..., 1], a[..., 0], -a[..., 3], a[..., 2]), axis=-1)
        out_anti = np.cos(np.pi * tt) * a + np.sin(np.pi * tt) * perp
        out = np.where(antipodal[..., None], out_anti, out)
    # exact end points whatever the case
    out = np.where(tt == 0.0, a, np.where(tt == 1.0, b, out))
    return out


def _unit1(q: npt.ArrayLike, name: str) -> tuple[FloatArray, list[float] | None]:
    """:func:`_unit` with a plain-float fast path for one quaternion (4,): (unit array, its 4 floats or None)."""
    arr = _as_float_array(q, name)
    if arr.shape != (4,):
        return _unit(arr, name), None
    v: list[float] = arr.tolist()
    n2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2] + v[3] * v[3]
    if not _TINY_NORM2 <= n2 < math.inf:  # NaN, inf, zero, huge or tiny: the general rules and messages
        return _unit(arr, name), None
    if abs(n2 - 1.0) <= 1e-15:
        return arr, v  # unit to rounding: bit for bit
    s = 1.0 / math.sqrt(n2)
    v = [v[0] * s, v[1] * s, v[2] * s, v[3] * s]
    return np.array(v), v


def _slerp_pair(a: list[float], b: list[float], t: FloatArray | float, shortest: bool) -> FloatArray | None:
    """slerp of one pair of unit quaternions (4 floats each) at t (a float or an array): two sines per t,
    in plain floats for a scalar t, else an (M, 2) @ (2, 4) product in cache-sized blocks (about 2x faster
    for long t). None when the pair needs the general path (closer than 1e-9 rad, or antipodal)."""
    if shortest and a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3] < 0:
        b = [-b[0], -b[1], -b[2], -b[3]]
    dm = math.hypot(b[0] - a[0], b[1] - a[1], b[2] - a[2], b[3] - a[3])
    th = 2.0 * math.atan2(dm, math.hypot(b[0] + a[0], b[1] + a[1], b[2] + a[2], b[3] + a[3]))  # q-space angle
    if not _SLERP_LERP_EPS <= th <= math.pi - _SLERP_LERP_EPS:
        return None
    inv_s = 1.0 / math.sin(th)
    if not isinstance(t, np.ndarray) or t.ndim == 0:
        ts = float(t)
        if ts == 0.0 or ts == 1.0:  # exact end points
            return np.array(a if ts == 0.0 else b)
        c0 = math.sin((1.0 - ts) * th) * inv_s
        c1 = math.sin(ts * th) * inv_s
        return np.array([c0 * a[0] + c1 * b[0], c0 * a[1] + c1 * b[1], c0 * a[2] + c1 * b[2], c0 * a[3] + c1 * b[3]])
    tf, n = t.reshape(-1), t.size
    ab, out = np.array([a, b]), np.empty((t.size, 4))
    coef = np.empty((2, min(n, _BLOCK)))
    for s0 in range(0, n, _BLOCK):
        e0 = min(n, s0 + _BLOCK)
        tb, cb = tf[s0:e0], coef[:, : e0 - s0]
        np.subtract(1.0, tb, out=cb[0])
        cb[1] = tb
        cb *= th  # (1 - t) th, t th
        np.sin(cb, out=cb)
        cb *= inv_s
        np.matmul(cb.T, ab, out=out[s0:e0])
    # exact end points whatever the rounding of sin(th) * (1 / sin(th))
    if n <= 64:  # a short t: in plain floats
        for i, v in enumerate(tf.tolist()):
            if v == 0.0 or v == 1.0:
                out[i] = a if v == 0.0 else b
    else:
        out[tf == 0.0] = ab[0]
        out[tf == 1.0] = ab[1]
    return out.reshape(t.shape + (4,))
