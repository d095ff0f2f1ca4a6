"""Quaternion algebra used everywhere (model.md §2).

Quaternions are scalar-first, ``a = [a0, a1, a2, a3]``.  Every function broadcasts
over leading dimensions (``(..., 4)`` in, ``(..., 3, 3)`` etc. out) and is
*complex-safe*: only polynomial operations, so complex-step differentiation
(``derivatives.complex_step``) through these functions is exact.
"""

from __future__ import annotations

import numpy as np

E1 = np.array([1.0, 0.0, 0.0])


def _empty(shape, *arrays) -> np.ndarray:
    return np.empty(shape, dtype=np.result_type(*arrays, float))


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix, ``skew(v) @ w == cross(v, w)``; ``(..., 3) -> (..., 3, 3)``."""
    v = np.asarray(v)
    out = np.zeros(v.shape[:-1] + (3, 3), dtype=np.result_type(v, float))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


def cross(u: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Complex-safe cross product over the last axis (broadcasting)."""
    u0, u1, u2 = u[..., 0], u[..., 1], u[..., 2]
    w0, w1, w2 = w[..., 0], w[..., 1], w[..., 2]
    first = u1 * w2 - u2 * w1
    out = _empty(first.shape + (3,), u, w)
    out[..., 0] = first
    out[..., 1] = u2 * w0 - u0 * w2
    out[..., 2] = u0 * w1 - u1 * w0
    return out


def dot(u: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Complex-safe (non-conjugating) dot product over the last axis."""
    if u.shape[-1] == 3 and w.shape[-1] == 3:  # unrolled: the hot case, cheaper than a reduction
        return u[..., 0] * w[..., 0] + u[..., 1] * w[..., 1] + u[..., 2] * w[..., 2]
    return np.sum(u * w, axis=-1)


def rotation_matrix(a: np.ndarray) -> np.ndarray:
    """``A(a) = (a0² - v·v) I + 2 v vᵀ + 2 a0 skew(v)`` (model.md §2); ``(..., 4) -> (..., 3, 3)``."""
    a0 = a[..., 0]
    v = a[..., 1:]
    eye = np.eye(3)
    return (
        (a0 * a0 - dot(v, v))[..., None, None] * eye
        + 2.0 * v[..., :, None] * v[..., None, :]
        + 2.0 * a0[..., None, None] * skew(v)
    )


def rotation_matrix_rate(a: np.ndarray, c: np.ndarray) -> np.ndarray:
    """``∂A(a)/∂a · c``, the rate of ``A(a)`` when ``a`` moves along ``c`` (A is quadratic in a):
    ``2 [(a0 c0 - v·c_v) I + v c_vᵀ + c_v vᵀ + skew(a0 c_v + c0 v)]``; ``(..., 3, 3)``."""
    a0, v = a[..., 0], a[..., 1:]
    c0, cv = c[..., 0], c[..., 1:]
    outer = v[..., :, None] * cv[..., None, :]
    return 2.0 * ((a0 * c0 - dot(v, cv))[..., None, None] * np.eye(3) + outer + np.swapaxes(outer, -1, -2)
                  + skew(a0[..., None] * cv + c0[..., None] * v))


# G(a) and E(a) are signed permutations of the entries of a: one gather and one product
_G_INDEX = np.array([[1, 0, 3, 2], [2, 3, 0, 1], [3, 2, 1, 0]])
_G_SIGN = np.array([[-1.0, 1.0, 1.0, -1.0], [-1.0, -1.0, 1.0, 1.0], [-1.0, 1.0, -1.0, 1.0]])
_E_SIGN = np.array([[-1.0, 1.0, -1.0, 1.0], [-1.0, 1.0, 1.0, -1.0], [-1.0, -1.0, 1.0, 1.0]])


def G_matrix(a: np.ndarray) -> np.ndarray:
    """``G(a) = [-v, a0 I - skew(v)]`` (3x4); body angular velocity ``w' = 2 G(a) da``."""
    return a[..., _G_INDEX] * _G_SIGN


def E_matrix(a: np.ndarray) -> np.ndarray:
    """``E(a) = [-v, a0 I + skew(v)]`` (3x4); inertial angular velocity ``w = 2 E(a) da``."""
    return a[..., _G_INDEX] * _E_SIGN


def G_times(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``G(a) b`` for 4-vectors ``b`` without forming ``G``: ``-v b0 + a0 b_v - v x b_v``."""
    v, bv = a[..., 1:], b[..., 1:]
    return -v * b[..., :1] + a[..., :1] * bv - cross(v, bv)


def G_transpose_times(a: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``G(a)ᵀ y`` for 3-vectors ``y``: ``[-v·y, a0 y + v x y]``."""
    v = a[..., 1:]
    head = -dot(v, y)
    out = _empty(head.shape + (4,), a, y)
    out[..., 0] = head
    out[..., 1:] = a[..., :1] * y + cross(v, y)
    return out


def quat_mul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product ``p ⊗ q``; with it ``A(p ⊗ q) = A(p) A(q)`` (model.md §8)."""
    p0, pv = p[..., :1], p[..., 1:]
    q0, qv = q[..., :1], q[..., 1:]
    head = p0[..., 0] * q0[..., 0] - dot(pv, qv)
    out = _empty(head.shape + (4,), p, q)
    out[..., 0] = head
    out[..., 1:] = p0 * qv + q0 * pv + cross(pv, qv)
    return out


def quat_conj(a: np.ndarray) -> np.ndarray:
    """Conjugate ``a* = [a0, -v]``."""
    return np.concatenate([a[..., :1], -a[..., 1:]], axis=-1)


def right_product_matrix(q: np.ndarray) -> np.ndarray:
    """4x4 matrix ``R(q)`` with ``p ⊗ q = R(q) p``."""
    q0, q1, q2, q3 = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            np.stack([q0, -q1, -q2, -q3], axis=-1),
            np.stack([q1, q0, q3, -q2], axis=-1),
            np.stack([q2, -q3, q0, q1], axis=-1),
            np.stack([q3, q2, -q1, q0], axis=-1),
        ],
        axis=-2,
    )


def left_product_matrix(p: np.ndarray) -> np.ndarray:
    """4x4 matrix ``L(p)`` with ``p ⊗ q = L(p) q``."""
    p0, p1, p2, p3 = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    return np.stack(
        [
            np.stack([p0, -p1, -p2, -p3], axis=-1),
            np.stack([p1, p0, -p3, p2], axis=-1),
            np.stack([p2, p3, p0, -p1], axis=-1),
            np.stack([p3, -p2, p1, p0], axis=-1),
        ],
        axis=-2,
    )


def rotate(a: np.ndarray, h: np.ndarray) -> np.ndarray:
    """``A(a) h`` without forming the matrix; ``a (..., 4)``, ``h (..., 3)``."""
    a0 = a[..., 0:1]
    v = a[..., 1:]
    return (a0 * a0 - dot(v, v)[..., None]) * h + 2.0 * v * dot(v, h)[..., None] + 2.0 * a0 * cross(v, h)


def rotate_derivative(a: np.ndarray, h: np.ndarray) -> np.ndarray:
    """``∂(A(a) h)/∂a`` (..., 3, 4) for a fixed vector ``h``; linear in ``a``.

    ``∂/∂a0 = 2 a0 h + 2 v x h``, ``∂/∂v = -2 h vᵀ + 2 (v·h) I + 2 v hᵀ - 2 a0 skew(h)``.
    """
    h = np.broadcast_to(h, a.shape[:-1] + (3,))
    a0 = a[..., 0]
    v = a[..., 1:]
    out = _empty(a.shape[:-1] + (3, 4), a, h)
    out[..., :, 0] = 2.0 * (a0[..., None] * h + cross(v, h))
    d_v = 2.0 * (v[..., :, None] * h[..., None, :] - h[..., :, None] * v[..., None, :])
    vh = 2.0 * dot(v, h)
    d_v[..., 0, 0] += vh
    d_v[..., 1, 1] += vh
    d_v[..., 2, 2] += vh
    two_a0 = 2.0 * a0
    d_v[..., 0, 1] += two_a0 * h[..., 2]
    d_v[..., 0, 2] -= two_a0 * h[..., 1]
    d_v[..., 1, 0] -= two_a0 * h[..., 2]
    d_v[..., 1, 2] += two_a0 * h[..., 0]
    d_v[..., 2, 0] += two_a0 * h[..., 1]
    d_v[..., 2, 1] -= two_a0 * h[..., 0]
    out[..., :, 1:] = d_v
    return out


def rotate_directional(a: np.ndarray, h: np.ndarray, c: np.ndarray) -> np.ndarray:
    """``∂(A(a) h)/∂a · c``, the rate of ``A(a) h`` when ``a`` moves along ``c`` (..., 3):
    ``2 [(a0 c0 - v·c_v) h + v (c_v·h) + c_v (v·h) + (a0 c_v + c0 v) x h]``."""
    a0, v = a[..., :1], a[..., 1:]
    c0, cv = c[..., :1], c[..., 1:]
    return 2.0 * ((a0 * c0 - dot(v, cv)[..., None]) * h + v * dot(cv, h)[..., None]
                  + cv * dot(v, h)[..., None] + cross(a0 * cv + c0 * v, h))


def rotate_gradient(a: np.ndarray, h: np.ndarray, e: np.ndarray) -> np.ndarray:
    """``∂(e · A(a) h)/∂a`` (..., 4) for fixed ``h``, ``e``; equals ``rotate_derivative(a, h)ᵀ e``:
    ``[2 a0 (e·h) + 2 v·(h x e), -2 v (e·h) + 2 e (v·h) + 2 h (v·e) + 2 a0 (h x e)]``."""
    a0 = a[..., :1]
    v = a[..., 1:]
    eh = dot(e, h)[..., None]
    hxe = cross(h, e)
    head = 2.0 * (a0[..., 0] * eh[..., 0] + dot(v, hxe))
    out = _empty(head.shape + (4,), a, h, e)
    out[..., 0] = head
    out[..., 1:] = 2.0 * (-v * eh + e * dot(v, h)[..., None] + h * dot(v, e)[..., None] + a0 * hxe)
    return out


def axis_e1(a: np.ndarray) -> np.ndarray:
    """``f(a) = A(a) e1``, the cross section's first axis (model.md §6)."""
    a0, a1, a2, a3 = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    return np.stack(
        [a0 * a0 + a1 * a1 - a2 * a2 - a3 * a3, 2.0 * (a1 * a2 + a0 * a3), 2.0 * (a1 * a3 - a0 * a2)],
        axis=-1,
    )


def axis_e1_derivative(a: np.ndarray) -> np.ndarray:
    """``F(a) = ∂f/∂a`` (..., 3, 4), linear in ``a``, so ``F(a) a = 2 f(a)``."""
    a0, a1, a2, a3 = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    return 2.0 * np.stack(
        [
            np.stack([a0, a1, -a2, -a3], axis=-1),
            np.stack([a3, a2, a1, a0], axis=-1),
            np.stack([-a2, a3, -a0, a1], axis=-1),
        ],
        axis=-2,
    )


def quat_from_rotvec(phi: np.ndarray) -> np.ndarray:
    """Unit quaternion of the rotation vector ``phi`` (angle * axis), real input only."""
    phi = np.asarray(phi, dtype=float)
    angle = np.linalg.norm(phi, axis=-1)
    half = 0.5 * angle
    # sin(x/2)/x with its series near 0
    small = angle < 1e-8
    k = np.where(small, 0.5 - angle**2 / 48.0, np.sin(half) / np.where(small, 1.0, angle))
    return np.concatenate([np.cos(half)[..., None], k[..., None] * phi], axis=-1)


def quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (a0 >= 0) of a rotation matrix (Shepperd's method), real input only."""
    R = np.asarray(R, dtype=float)
    flat = R.reshape(-1, 3, 3)
    out = np.empty((flat.shape[0], 4))
    for k, m in enumerate(flat):
        tr = np.trace(m)
        cand = np.array([tr, m[0, 0], m[1, 1], m[2, 2]])
        i = int(np.argmax(cand))
        if i == 0:
            s = 2.0 * np.sqrt(1.0 + tr)
            q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
        else:
            j, l = (i % 3) + 1, ((i + 1) % 3) + 1
            ii, jj, ll = i - 1, j - 1, l - 1
            s = 2.0 * np.sqrt(1.0 + m[ii, ii] - m[jj, jj] - m[ll, ll])
            q = np.zeros(4)
            q[0] = (m[ll, jj] - m[jj, ll]) / s
            q[i] = 0.25 * s
            q[j] = (m[jj, ii] + m[ii, jj]) / s
            q[l] = (m[ll, ii] + m[ii, ll]) / s
        q = np.asarray(q)
        out[k] = q if q[0] >= 0 else -q
    return out.reshape(R.shape[:-2] + (4,))
