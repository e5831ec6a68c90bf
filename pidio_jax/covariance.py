"""Noise covariance and bias Jacobians of the IMU preintegration.

:func:`preintegrate_covariance` propagates the 9x9 covariance of the preintegration error
[rot, vel, pos] with closed-form per-sample Jacobians (Forster et al., TRO 2017, generalised to
the accurate increment of Henawy et al.; the derivation is in the comment above
``_cov_transition``). :func:`bias_jacobians` gives the first-order sensitivities of a
preintegration to the gyro and accelerometer biases and :func:`bias_correct` applies them
(Forster et al., eq. 44). The kernels they build on (increments, composition, scans) are those
of :mod:`pidio_jax.preintegration`; the package re-exports the public names of both
(``pidio_jax.preintegrate_covariance``).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from pidio_jax import lie
from pidio_jax.preintegration import (
    Preintegration,
    _blocked_scan,
    _compose_components,
    _from_components,
    _identity_components,
    _increment_components,
    _matvec,
    _packed_samples,
    _prepare,
    _subtract_biases,
    _unpack,
)

__all__ = ["BiasJacobians", "preintegrate_covariance", "bias_jacobians", "bias_correct"]


class BiasJacobians(NamedTuple):
    """First-order sensitivities of a Preintegration to the biases, each (..., 3, 3).

    ``d_rot_d_gyro_bias`` maps a gyro bias change to the right perturbation of delta_rot:
    dR(b + db) ~= dR(b) Exp(d_rot_d_gyro_bias @ db_g). The others are plain derivatives.
    """

    d_rot_d_gyro_bias: jax.Array
    d_vel_d_gyro_bias: jax.Array
    d_vel_d_acc_bias: jax.Array
    d_pos_d_gyro_bias: jax.Array
    d_pos_d_acc_bias: jax.Array




# --------------------------------------------------------------------------------------------
# Noise covariance: closed-form Jacobians
#
# Error of a Preintegration (public convention): dR_true = dR Exp(e_rot) (right perturbation),
# v_true = v + e_vel, p_true = p + e_pos. With the step R' = R dR_k, v' = v + R dv_k,
# p' = p + v h + R dp_k of the increment dR_k = Exp(Theta), dv_k = Gamma_v(Theta) a h,
# dp_k = Lambda_p(Theta) a h^2 (accurate: Gamma_v = Gamma, Lambda_p = Lambda; Forster: I, I/2),
# Theta = w h, and the noise entering as w - n_g, a - n_a, differentiation gives (Forster et al.,
# TRO 2017, eqs. 59-63, generalised to the accurate increment of Henawy et al.)
#
#   A = [[dR_k^T, 0, 0], [-R dv_k^, I, 0], [-R dp_k^, h I, I]],
#   B = -[[J_r(Theta) h, 0], [R G h^2, R Gamma_v h], [R L h^3, R Lambda_p h^2]],
#
# with G = d(Gamma(Theta) a)/dTheta, L = d(Lambda(Theta) a)/dTheta (zero for Forster). For
# Gamma a = a + B(x) K a + C(x) K^2 a, x = theta^2, K a = Theta x a and
# K^2 a = Theta (Theta . a) - x a:
#
#   G = 2 (B' K a + C' K^2 a - C a) Theta^T + C Theta a^T + C (Theta . a) I - B a^
#   L = 2 (C' K a + D' K^2 a - D a) Theta^T + D Theta a^T + D (Theta . a) I - C a^
#
# (primes: d/dx, from the Taylor series / closed forms of lie.coefficients_from_sq by jvp).
# The propagation runs in the *left* (start-frame) form psi = R e_rot, in which
# A = [[I, 0, 0], [-(R dv_k)^, I, 0], [-(R dp_k)^, h I, I]] (unipotent, cheap) and, since
# R dR_k J_r = R Gamma, B = -blockdiag(R, R, R) [[Gamma, 0], [h G, Gamma_v], [h^2 L, h Lambda_p]] h;
# the rotation rows and columns are turned back by R^T at the end. Every 3x3 block is a nested
# tuple of arrays of the batch shape (as the other kernels here), so XLA vectorises over windows.


def _m3(f):
    return tuple(tuple(f(i, j) for j in range(3)) for i in range(3))


def _mm(a, b):
    """a @ b for 3x3 nested tuples."""
    return _m3(lambda i, j: a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j])


def _mmt(a, b):
    """a @ b^T."""
    return _m3(lambda i, j: a[i][0] * b[j][0] + a[i][1] * b[j][1] + a[i][2] * b[j][2])


def _tmm(a, b):
    """a^T @ b."""
    return _m3(lambda i, j: a[0][i] * b[0][j] + a[1][i] * b[1][j] + a[2][i] * b[2][j])


def _tr(a):
    return _m3(lambda i, j: a[j][i])


def _sym(a):
    """The symmetric matrix with the upper triangle of ``a`` (its lower one is never computed)."""
    return _m3(lambda i, j: a[min(i, j)][max(i, j)])


def _add(*ms):
    def entry(i, j):
        out = ms[0][i][j]
        for m in ms[1:]:
            out = out + m[i][j]
        return out

    return _m3(entry)


def _scale(m, c):
    return _m3(lambda i, j: c * m[i][j])


def _cross(u, v):
    return (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])


def _mv(m, v):
    return tuple(m[i][0] * v[0] + m[i][1] * v[1] + m[i][2] * v[2] for i in range(3))


def _outer(u, v):
    return _m3(lambda i, j: u[i] * v[j])


def _mat_hat(m, u):
    """m @ hat(u): row i is m_i x u."""
    return tuple(_cross(m[i], u) for i in range(3))


def _hat_mat(u, m):
    """hat(u) @ m: column j is u x m[:, j]."""
    cols = [_cross(u, (m[0][j], m[1][j], m[2][j])) for j in range(3)]
    return _m3(lambda i, j: cols[j][i])


def _scaled_cols(m, q):
    """m @ diag(q)."""
    return _m3(lambda i, j: m[i][j] * q[j])


class _Cov(NamedTuple):
    """9x9 covariance as its 6 distinct 3x3 blocks (rr, vv, pp symmetric)."""

    rr: tuple
    rv: tuple
    rp: tuple
    vv: tuple
    vp: tuple
    pp: tuple


_SYM_BLOCKS = ("rr", "vv", "pp")
_UPPER = tuple((i, j) for i in range(3) for j in range(i, 3))


def _cov_pack(c: _Cov) -> tuple:
    """Flat tuple of the 45 distinct entries (the scan carry)."""
    out = []
    for name, block in zip(_Cov._fields, c, strict=True):
        idx = _UPPER if name in _SYM_BLOCKS else [(i, j) for i in range(3) for j in range(3)]
        out.extend(block[i][j] for i, j in idx)
    return tuple(out)


def _cov_unpack(flat) -> _Cov:
    blocks, k = [], 0
    for name in _Cov._fields:
        if name in _SYM_BLOCKS:
            entries = dict(zip(_UPPER, flat[k:k + 6], strict=True))
            blocks.append(_m3(lambda i, j, e=entries: e[min(i, j), max(i, j)]))
            k += 6
        else:
            blocks.append(_m3(lambda i, j, e=flat[k:k + 9]: e[3 * i + j]))
            k += 9
    return _Cov(*blocks)


def _cov_transition(c: _Cov, u, s, h) -> _Cov:
    """A C A^T for the left-form transition A = [[I, 0, 0], [-u^, I, 0], [-s^, h I, I]]."""
    vr, pr, pv = _tr(c.rv), _tr(c.rp), _tr(c.vp)
    neg = lambda m: _scale(m, -1.0)  # noqa: E731
    # rows of A C: (row_v) = [vr - u^ rr, vv - u^ rv, vp - u^ rp], (row_p) likewise
    v_r = _add(vr, neg(_hat_mat(u, c.rr)))
    v_v = _add(c.vv, neg(_hat_mat(u, c.rv)))
    v_p = _add(c.vp, neg(_hat_mat(u, c.rp)))
    p_r = _add(pr, _scale(vr, h), neg(_hat_mat(s, c.rr)))
    p_v = _add(pv, _scale(c.vv, h), neg(_hat_mat(s, c.rv)))
    p_p = _add(c.pp, _scale(c.vp, h), neg(_hat_mat(s, c.rp)))
    return _Cov(
        rr=c.rr,
        rv=_add(_mat_hat(c.rr, u), c.rv),
        rp=_add(_mat_hat(c.rr, s), _scale(c.rv, h), c.rp),
        vv=_sym(_add(_mat_hat(v_r, u), v_v)),
        vp=_add(_mat_hat(v_r, s), _scale(v_v, h), v_p),
        pp=_sym(_add(_mat_hat(p_r, s), _scale(p_v, h), p_p)),
    )


def _body_factors(w, a, h, method):
    """Per-sample body-frame factors of the noise input, for all samples at once (no scan).

    Returns (increment components, factors): factors are the 3x3 matrices Gamma and, for the
    accurate method, h G, h^2 L and h Lambda (see the derivation above), with
    Bh = [[R Gamma, 0], [h R G, R Gamma_v], [h^2 R L, h R Lambda_p]] and B Q B^T = h Bh
    diag(qg, qa) Bh^T for the state rotation R. Computing them before the scan leaves the scan
    body only products with R: XLA on CPU fuses every output of a step into its own kernel and
    recomputes shared intermediates in each, so shallow expressions there matter (~5x).
    """
    th = (w[0] * h, w[1] * h, w[2] * h)
    th2 = th[0] * th[0] + th[1] * th[1] + th[2] * th[2]
    if method == "forster":
        co, dco = lie.coefficients_from_sq(th2), None
    else:
        co, dco = jax.jvp(lie.coefficients_from_sq, (th2,), (jnp.ones_like(th2),))
    inc = _increment_components(w, a, h, method, co=co)
    eye = lambda i, j: 1.0 if i == j else 0.0  # noqa: E731

    def hat_entry(v, i, j):  # hat(v)[i][j]
        return {(0, 1): -v[2], (0, 2): v[1], (1, 0): v[2], (1, 2): -v[0], (2, 0): -v[1],
                (2, 1): v[0]}.get((i, j), 0.0)

    def poly(c0, c1, c2):  # c0 I + c1 K + c2 K^2, K^2 = Theta Theta^T - theta^2 I
        return _m3(lambda i, j: c0 * eye(i, j) + c1 * hat_entry(th, i, j)
                   + c2 * (th[i] * th[j] - eye(i, j) * th2) if i != j
                   else c0 + c2 * (th[i] * th[i] - th2))

    gamma = poly(1.0, co.b, co.c)
    if method == "forster":
        return inc, (gamma,)
    k1 = _cross(th, a)  # K a
    k2 = _cross(th, k1)  # K^2 a
    ta = th[0] * a[0] + th[1] * a[1] + th[2] * a[2]

    def d_term(c1, dc1, dc2, c2, scale):  # scale (2 (c1' Ka + c2' K^2 a - c2 a) Theta^T + ...)
        m = tuple(2.0 * (dc1 * k1[i] + dc2 * k2[i] - c2 * a[i]) for i in range(3))

        def entry(i, j):
            out = m[i] * th[j] + c2 * th[i] * a[j]
            out = out + c2 * ta if i == j else out - c1 * hat_entry(a, i, j)
            return scale * out

        return _m3(entry)

    g = d_term(co.b, dco.b, dco.c, co.c, h)  # h G
    lam = d_term(co.c, dco.c, dco.d, co.d, h * h)  # h^2 L
    return inc, (gamma, g, lam, _scale(poly(0.5, co.c, co.d), h))


def _cov_noise(r, h, factors, method, qg, qa) -> _Cov:
    """B Q B^T (left form) of one sample at state rotation r; qg, qa 3-tuples (per Hz)."""
    qgh = tuple(q * h for q in qg)
    qah = tuple(q * h for q in qa)
    p1 = _mm(r, factors[0])  # R Gamma
    p1q = _scaled_cols(p1, qgh)
    rr = _sym(_mmt(p1q, p1))
    if method == "forster":  # G = L = 0, Gamma_v = I, Lambda_p = I / 2
        rqr = _sym(_mmt(_scaled_cols(r, qah), r))
        zero = _m3(lambda i, j: jnp.zeros_like(h))
        return _Cov(rr, zero, zero, rqr, _scale(rqr, 0.5 * h), _scale(rqr, 0.25 * h * h))
    g2, g3, f3 = (_mm(r, f) for f in factors[1:])  # h R G, h^2 R L, h R Lambda
    g2q = _scaled_cols(g2, qgh)
    p1a = _scaled_cols(p1, qah)  # Gamma_v = Gamma: the vel row's acc block is p1 too
    return _Cov(
        rr=rr,
        rv=_mmt(p1q, g2),
        rp=_mmt(p1q, g3),
        vv=_sym(_add(_mmt(g2q, g2), _mmt(p1a, p1))),
        vp=_add(_mmt(g2q, g3), _mmt(p1a, f3)),
        pp=_sym(_add(_mmt(_scaled_cols(g3, qgh), g3), _mmt(_scaled_cols(f3, qah), f3))),
    )


def _covariance_scan(packed, method, qg, qa):
    """Sequential state and left-form covariance over axis 0 of packed rows (N, M).

    The increments and body-frame noise factors of all samples are computed before the scan
    (:func:`_body_factors`); the carry is one (61, M) array (16 state, 45 covariance rows).
    """
    m = packed[0].shape[1:]
    dtype = packed[0].dtype
    w, a, h = _unpack(packed)
    xs = _body_factors(w, a, h, method)
    zeros = _Cov(*[_m3(lambda i, j: jnp.zeros(m, dtype))] * 6)
    init_state = _identity_components(m, dtype)
    treedef = jax.tree_util.tree_structure((init_state, _cov_pack(zeros)))
    init = jnp.stack(jax.tree_util.tree_leaves((init_state, _cov_pack(zeros))))

    def body(carry, x):
        state, flat = jax.tree_util.tree_unflatten(treedef, list(carry))
        inc, factors = x
        r, h = state.rot, inc.t
        cov = _cov_transition(_cov_unpack(flat), _mv(r, inc.vel), _mv(r, inc.pos), h)
        noise = _cov_noise(r, h, factors, method, qg, qa)
        cov = _Cov(*[_add(x, y) for x, y in zip(cov, noise, strict=True)])
        out = (_compose_components(state, inc), _cov_pack(cov))
        return jnp.stack(jax.tree_util.tree_leaves(out)), None

    final, _ = jax.lax.scan(body, init, xs)
    state, flat = jax.tree_util.tree_unflatten(treedef, list(final))
    return state, _cov_unpack(flat)


def _cov_to_right(rot, c: _Cov) -> jax.Array:
    """The (..., 9, 9) covariance of [e_rot, e_vel, e_pos] from the left form (e_rot = R^T psi)."""
    rr = _sym(_mm(_tmm(rot, c.rr), rot))
    rv, rp = _tmm(rot, c.rv), _tmm(rot, c.rp)
    blocks = ((rr, rv, rp), (_tr(rv), c.vv, c.vp), (_tr(rp), _tr(c.vp), c.pp))
    rows = [jnp.stack([blocks[bi][bj][i][j] for bj in range(3) for j in range(3)], axis=-1)
            for bi in range(3) for i in range(3)]
    return jnp.stack(rows, axis=-2)


def _error(nominal: Preintegration, other: Preintegration):
    """First-order error vector [vee(dR^T dR'), dv' - dv, dp' - dp] (exact Jacobian at 0)."""
    rot_err = lie.vee(jnp.swapaxes(nominal.delta_rot, -1, -2) @ other.delta_rot)
    return jnp.concatenate(
        [rot_err, other.delta_vel - nominal.delta_vel, other.delta_pos - nominal.delta_pos]
    )


def _prepare_covariance(gyro, acc, dt, method, gyro_bias, acc_bias, gyro_noise_density,
                        acc_noise_density):
    gyro, acc, dt, bg, ba, _ = _prepare(gyro, acc, dt, method, gyro_bias, acc_bias)
    gyro, acc, dt = _subtract_biases(gyro, acc, dt, bg, ba)
    qg = jnp.asarray(gyro_noise_density, gyro.dtype)
    qa = jnp.asarray(acc_noise_density, gyro.dtype)
    for name, q in (("gyro_noise_density", qg), ("acc_noise_density", qa)):
        if q.shape not in ((), (1,), (3,)):
            raise ValueError(f"{name} must be a scalar or have shape (3,); got {q.shape}")
    return gyro, acc, dt, jnp.broadcast_to(qg, (3,)), jnp.broadcast_to(qa, (3,))


def preintegrate_covariance(
    gyro, acc, dt, *, gyro_noise_density, acc_noise_density, method: str = "accurate",
    gyro_bias=None, acc_bias=None,
) -> tuple[Preintegration, jax.Array]:
    """Preintegration and the 9x9 covariance of its error [rot, vel, pos].

    The error is the right rotation perturbation dR_true = dR Exp(e_rot) and additive velocity
    and position errors. Each step is linearised with closed-form Jacobians A (9x9, state) and
    B (9x6, noise) (Forster et al., TRO 2017, and their analytic derivative for the accurate
    increment; derivation above ``_cov_transition`` in the source) and
    Sigma <- A Sigma A^T + B Q B^T, Sigma_0 = 0, with Q = diag(sigma_g^2, sigma_a^2) / dt:
    the noise densities are continuous-time variances per Hz, as GTSAM's
    ``PreintegrationParams.gyroscopeCovariance`` / ``accelerometerCovariance`` (diagonal).
    The result equals the autodiff linearisation of the step function to rounding.

    Args:
      gyro, acc, dt: as in :func:`preintegrate`.
      gyro_noise_density: scalar or (3,) sigma_g^2 in (rad/s)^2 / Hz.
      acc_noise_density: scalar or (3,) sigma_a^2 in (m/s^2)^2 / Hz.
      method, gyro_bias, acc_bias: as in :func:`preintegrate`.

    Returns:
      (Preintegration, covariance (..., 9, 9)), in the input dtype (result type of gyro, acc,
      dt); the covariance is exactly symmetric.
    """
    gyro, acc, dt, qg, qa = _prepare_covariance(gyro, acc, dt, method, gyro_bias, acc_bias,
                                                gyro_noise_density, acc_noise_density)
    batch, n = gyro.shape[:-2], gyro.shape[-2]
    q3 = lambda q: tuple(q[i] for i in range(3))  # noqa: E731
    state, cov = _covariance_scan(_packed_samples(gyro, acc, dt, steps=n), method, q3(qg),
                                  q3(qa))
    pim = _from_components(state)
    cov = _cov_to_right(state.rot, cov)
    unflat = lambda x: x.reshape(batch + x.shape[1:])  # noqa: E731
    return jax.tree_util.tree_map(unflat, pim), unflat(cov)


def bias_jacobians(gyro, acc, dt, *, method: str = "accurate", gyro_bias=None,
                   acc_bias=None) -> tuple[Preintegration, BiasJacobians]:
    """Preintegration and its first-order Jacobians with respect to the gyro and acc biases.

    Args:
      gyro, acc, dt, method: as in :func:`preintegrate`.
      gyro_bias, acc_bias: (..., 3) linearisation point (default zero).

    Returns:
      (Preintegration at the given biases, BiasJacobians with (..., 3, 3) entries).
    """
    gyro, acc, dt, bg, ba, _ = _prepare(gyro, acc, dt, method, gyro_bias, acc_bias)
    batch = gyro.shape[:-2]
    dtype = gyro.dtype
    bg = jnp.zeros(batch + (3,), dtype) if bg is None else jnp.broadcast_to(bg[..., 0, :],
                                                                             batch + (3,))
    ba = jnp.zeros(batch + (3,), dtype) if ba is None else jnp.broadcast_to(ba[..., 0, :],
                                                                             batch + (3,))

    def single(w, a, h, b_g, b_a):
        def run(db):
            flat = _blocked_scan((w - (b_g + db[:3]))[None], (a - (b_a + db[3:]))[None],
                                 h[None], method, cumulative=False)
            return jax.tree_util.tree_map(lambda x: x[0], _from_components(flat))

        nominal = run(jnp.zeros(6, dtype))
        jac = jax.jacfwd(lambda db: _error(nominal, run(db)))(jnp.zeros(6, dtype))
        return nominal, BiasJacobians(jac[:3, :3], jac[3:6, :3], jac[3:6, 3:], jac[6:, :3],
                                      jac[6:, 3:])

    fn = single
    for _ in batch:
        fn = jax.vmap(fn)
    return fn(gyro, acc, dt, bg, ba)


def bias_correct(pim: Preintegration, jac: BiasJacobians, delta_gyro_bias,
                 delta_acc_bias) -> Preintegration:
    """First-order update of a preintegration for a bias change (Forster et al., eq. 44).

    Args:
      pim: Preintegration computed at biases b. jac: its BiasJacobians.
      delta_gyro_bias, delta_acc_bias: (..., 3) change b_new - b.
    """
    dbg = jnp.asarray(delta_gyro_bias, pim.delta_vel.dtype)
    dba = jnp.asarray(delta_acc_bias, pim.delta_vel.dtype)
    return Preintegration(
        delta_rot=pim.delta_rot @ lie.so3_exp(_matvec(jac.d_rot_d_gyro_bias, dbg)),
        delta_vel=pim.delta_vel + _matvec(jac.d_vel_d_gyro_bias, dbg)
        + _matvec(jac.d_vel_d_acc_bias, dba),
        delta_pos=pim.delta_pos + _matvec(jac.d_pos_d_gyro_bias, dbg)
        + _matvec(jac.d_pos_d_acc_bias, dba),
        delta_t=pim.delta_t,
    )
