"""IMU preintegration: Forster's on-manifold method and the accurate (switched linear) method.

Notation (pypose/GTSAM vocabulary): ``gyro`` is the measured angular rate (rad/s), ``acc`` the
measured specific force (m/s^2, gravity included), ``dt`` the interval from sample k to k+1 (s).
For one sample, with :math:`\\Theta = (\\tilde\\omega - b_g)\\Delta t` and
:math:`\\tilde a = acc - b_a`, the per-sample *increment* is

.. math::

    \\delta R = \\mathrm{Exp}(\\Theta), \\quad
    \\delta v = \\Gamma(\\Theta)\\,\\tilde a\\,\\Delta t, \\quad
    \\delta p = \\Lambda(\\Theta)\\,\\tilde a\\,\\Delta t^2,

with :math:`\\Gamma = I + B K + C K^2` and :math:`\\Lambda = \\tfrac12 I + C K + D K^2` for the
accurate method of Henawy et al. (rate and specific force constant in the *body* frame between
samples: the exact solution of the switched linear system), and :math:`\\Gamma = I`,
:math:`\\Lambda = \\tfrac12 I` for Forster et al. (acceleration constant in the world frame).
A step of the preintegration is the exact composition of the state with the increment:

.. math::

    \\Delta R \\leftarrow \\Delta R\\,\\delta R, \\quad
    \\Delta v \\leftarrow \\Delta v + \\Delta R\\,\\delta v, \\quad
    \\Delta p \\leftarrow \\Delta p + \\Delta v\\,\\Delta t + \\Delta R\\,\\delta p.

Composition is associative (it is the product of the 5x5 matrices
``[[dR, dv, dp], [0, 1, dt], [0, 0, 1]]``), so the sequential ``jax.lax.scan`` and the parallel
``jax.lax.associative_scan`` give the same result to rounding.

Implementation: states are held as components ("structure of arrays") so XLA vectorises over
windows. ``pi_features`` runs one ``chunk``-step scan over all chunks at once; ``preintegrate``
re-associates the sequence into 10-sample blocks scanned in parallel, then a scan over the block
totals; each scan step computes its sample's increment and composes it into the carry. The
associative form computes all increments at once and composes them with
``jax.lax.associative_scan`` on (..., 3, 3) arrays (fewer leaves, which is faster there). Under
``jit`` the value checks (NaN, inf, dt <= 0) cannot run on abstract values and
are skipped; shape checks always run. Use :func:`checked` to get the value checks under ``jit``.

Precision: :func:`preintegrate` and :func:`pi_features` compute in the inputs' dtype (the result
type of gyro, acc and dt: float32 or, with x64 enabled, float64), except that half-precision
floating inputs (float16, bfloat16; any float narrower than 32 bits), biases included, are
upcast to float32, integrated in float32 and the results cast back to the input dtype. Composing
hundreds of increments in half precision would lose several tenths of a degree per 200-sample
window; the upcast leaves only the rounding of the outputs (about 0.05 deg for a bfloat16
rotation matrix, 0.005 deg for float16). Gradients flow through the casts.

The noise covariance and the bias Jacobians (:func:`preintegrate_covariance`,
:func:`bias_jacobians`, :func:`bias_correct`) are in :mod:`pidio_jax.covariance`.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import checkify

from pidio_jax import constants, lie

__all__ = [
    "METHODS",
    "GRAVITY",
    "Preintegration",
    "NavState",
    "identity",
    "increment",
    "compose",
    "step",
    "preintegrate",
    "pi_features",
    "predict",
    "check_inputs",
    "checked",
]

METHODS = ("accurate", "forster")
#: Standard gravity (m/s^2) in a z-up world frame, as in GTSAM's ``MakeSharedU``.
GRAVITY = (0.0, 0.0, -constants.STANDARD_GRAVITY)


class Preintegration(NamedTuple):
    """Preintegrated measurements between two instants i and j.

    Attributes:
      delta_rot: (..., 3, 3) rotation matrix dR_ij = R_i^T R_j.
      delta_vel: (..., 3) m/s, dv_ij = R_i^T (v_j - v_i - g dt_ij).
      delta_pos: (..., 3) m, dp_ij = R_i^T (p_j - p_i - v_i dt_ij - g dt_ij^2 / 2).
      delta_t: (...) s, dt_ij.
    """

    delta_rot: jax.Array
    delta_vel: jax.Array
    delta_pos: jax.Array
    delta_t: jax.Array


class NavState(NamedTuple):
    """World-frame navigation state.

    rot (..., 3, 3) world-from-body rotation, vel (..., 3) m/s, pos (..., 3) m.
    """

    rot: jax.Array
    vel: jax.Array
    pos: jax.Array


# --------------------------------------------------------------------------------------------
# Input checks


def _is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def _float_dtype(*xs):
    dtype = jnp.result_type(*[jnp.asarray(x) for x in xs])
    if not jnp.issubdtype(dtype, jnp.floating):
        dtype = jnp.float32
    return dtype


def _compute_dtype(dtype):
    """float32 for a floating dtype narrower than 32 bits (float16, bfloat16), else ``dtype``."""
    return jnp.dtype(jnp.float32) if jnp.finfo(dtype).bits < 32 else jnp.dtype(dtype)


def _prepare(gyro, acc, dt, method, gyro_bias=None, acc_bias=None, *, upcast_half=False):
    """Validates shapes (always) and values (concrete inputs only); returns broadcast arrays.

    Returns (gyro, acc, dt, gyro_bias, acc_bias, input dtype): the arrays (biases None or
    (..., 1, 3)) are in the input dtype (the result type of gyro, acc, dt; float32 for integer
    inputs), or in float32 when ``upcast_half`` and the input dtype is narrower than 32 bits.
    """
    if method not in METHODS:
        raise ValueError(f"unknown preintegration method {method!r}; expected one of {METHODS}")
    in_dtype = _float_dtype(gyro, acc, dt)
    dtype = _compute_dtype(in_dtype) if upcast_half else in_dtype
    gyro = jnp.asarray(gyro, dtype)
    acc = jnp.asarray(acc, dtype)
    dt = jnp.asarray(dt, dtype)
    for name, x in (("gyro", gyro), ("acc", acc)):
        if x.ndim < 2 or x.shape[-1] != 3:
            raise ValueError(
                f"{name} must have shape (..., N, 3) (rad/s or m/s^2 per axis); got {x.shape}"
            )
    if gyro.shape[-2] == 0:
        raise ValueError("gyro and acc must hold at least one sample (N >= 1)")
    try:
        samples = jnp.broadcast_shapes(gyro.shape[:-1], acc.shape[:-1], dt.shape)
        if samples[-1:] != gyro.shape[-2:-1] or samples[-1:] != acc.shape[-2:-1]:
            raise ValueError  # dt may not broadcast the sample axis N itself
        shape = samples + (3,)
    except ValueError:
        raise ValueError(
            f"shapes do not broadcast: gyro {gyro.shape}, acc {acc.shape}, dt {dt.shape} "
            "(expected gyro, acc (..., N, 3) and dt a scalar or (..., N))"
        ) from None
    gyro = jnp.broadcast_to(gyro, shape)
    acc = jnp.broadcast_to(acc, shape)
    dt = jnp.broadcast_to(dt, shape[:-1])
    biases = []
    for name, b in (("gyro_bias", gyro_bias), ("acc_bias", acc_bias)):
        if b is None:
            biases.append(None)
            continue
        b = jnp.asarray(b, dtype)
        if b.ndim < 1 or b.shape[-1] != 3:
            raise ValueError(f"{name} must have shape (..., 3); got {b.shape}")
        try:
            jnp.broadcast_shapes(b.shape[:-1], shape[:-2])
        except ValueError:
            raise ValueError(
                f"{name} of shape {b.shape} does not broadcast against the batch shape {shape[:-2]}"
            ) from None
        biases.append(b[..., None, :])
    check_inputs(gyro, acc, dt, *[b for b in biases if b is not None])
    return gyro, acc, dt, biases[0], biases[1], in_dtype


def _cast_tree(tree, dtype):
    """Casts every array leaf of ``tree`` to ``dtype`` (no-op for leaves already in it)."""
    return jax.tree_util.tree_map(lambda x: x if x.dtype == dtype else x.astype(dtype), tree)


def _subtract_biases(gyro, acc, dt, bg, ba):
    """``gyro - bg``, ``acc - ba`` (either bias may be None), broadcast with ``dt`` against the
    biases' own batch shape."""
    if bg is None and ba is None:
        return gyro, acc, dt
    gyro = gyro if bg is None else gyro - bg
    acc = acc if ba is None else acc - ba
    shape = jnp.broadcast_shapes(gyro.shape, acc.shape)
    return jnp.broadcast_to(gyro, shape), jnp.broadcast_to(acc, shape), jnp.broadcast_to(
        dt, shape[:-1])


def check_inputs(gyro, acc, dt, *extra) -> None:
    """Raises ``ValueError`` for NaN/inf in the inputs or dt <= 0 (concrete arrays only).

    Traced values (inside ``jit``) are not inspected; see :func:`checked`.
    """
    named = [("gyro", gyro), ("acc", acc), ("dt", dt)] + [("bias", b) for b in extra]
    for name, x in named:
        if not _is_concrete(x):
            continue
        x = np.asarray(x)
        bad = ~np.isfinite(x)
        if bad.any():
            idx = tuple(int(i) for i in np.argwhere(bad)[0])
            raise ValueError(
                f"{name} contains {np.count_nonzero(bad)} non-finite value(s) (NaN or inf), "
                f"first at index {idx}: {x[idx]}"
            )
    if _is_concrete(dt):
        d = np.asarray(dt)
        if (d <= 0).any():
            idx = tuple(int(i) for i in np.argwhere(d <= 0)[0])
            raise ValueError(
                f"dt must be > 0 s (interval from sample k to k+1); first bad value {d[idx]} at "
                f"index {idx}"
            )


def _traced_checks(gyro, acc, dt):
    checkify.check(jnp.all(jnp.isfinite(gyro)), "gyro contains NaN or inf")
    checkify.check(jnp.all(jnp.isfinite(acc)), "acc contains NaN or inf")
    checkify.check(jnp.all(jnp.isfinite(dt)), "dt contains NaN or inf")
    checkify.check(jnp.all(dt > 0), "dt must be > 0 s")


def checked(fn: Callable, **static_kwargs) -> Callable:
    """Jit-compiled ``fn(gyro, acc, dt, ...)`` whose value checks also run on device.

    Example::

        pi = checked(pidio_jax.pi_features, chunk=10, method="accurate")
        feats = pi(gyro, acc, dt)   # raises ValueError if gyro has NaN, dt <= 0, ...

    Args:
      fn: ``preintegrate`` or ``pi_features`` (or any function of gyro, acc, dt, ...).
      **static_kwargs: keyword arguments bound statically (method, chunk, ...).

    Returns:
      A function with the same positional arguments that raises ``ValueError`` naming the
      problem when a check fails.
    """

    def body(gyro, acc, dt, *args):
        _traced_checks(jnp.asarray(gyro), jnp.asarray(acc), jnp.asarray(dt))
        return fn(gyro, acc, dt, *args, **static_kwargs)

    compiled = jax.jit(checkify.checkify(body))

    @functools.wraps(fn)
    def wrapper(gyro, acc, dt, *args):
        err, out = compiled(gyro, acc, dt, *args)
        msg = err.get()
        if msg is not None:
            raise ValueError(msg.split(" (check failed at")[0])
        return out

    return wrapper


# --------------------------------------------------------------------------------------------
# Per-sample transition and composition (pure functions of one unbatched step; they broadcast)


def identity(batch_shape=(), dtype=jnp.float32) -> Preintegration:
    """The empty preintegration (dR = I, dv = dp = 0, dt = 0) with the given batch shape."""
    return Preintegration(
        delta_rot=jnp.broadcast_to(jnp.eye(3, dtype=dtype), tuple(batch_shape) + (3, 3)),
        delta_vel=jnp.zeros(tuple(batch_shape) + (3,), dtype),
        delta_pos=jnp.zeros(tuple(batch_shape) + (3,), dtype),
        delta_t=jnp.zeros(tuple(batch_shape), dtype),
    )


# Internally a Preintegration is held as components ("structure of arrays"): rot a 3x3 nested
# tuple, vel and pos 3-tuples, t, each an array of the batch shape. XLA then vectorises every
# operation over the batch instead of over minor dimensions of size 3, which is 5-10x faster on
# CPU. The public functions convert at the boundary; the equations are written once, here.


class _Components(NamedTuple):
    rot: tuple
    vel: tuple
    pos: tuple
    t: jax.Array


def _to_components(pim: Preintegration) -> _Components:
    r, v, p, t = pim
    return _Components(tuple(tuple(r[..., i, j] for j in range(3)) for i in range(3)),
                       tuple(v[..., i] for i in range(3)), tuple(p[..., i] for i in range(3)), t)


def _from_components(c: _Components) -> Preintegration:
    rot = jnp.stack([jnp.stack(row, axis=-1) for row in c.rot], axis=-2)
    return Preintegration(rot, jnp.stack(c.vel, -1), jnp.stack(c.pos, -1), c.t)


def _increment_components(w, a, h, method: str, co=None) -> _Components:
    """Per-sample increment from gyro w and acc a (3-tuples of arrays) and dt h (bias removed).

    ``co``: the rotation coefficients of Theta = w h if already computed (else computed here).
    """
    if method not in METHODS:
        raise ValueError(f"unknown preintegration method {method!r}; expected one of {METHODS}")
    tx, ty, tz = w[0] * h, w[1] * h, w[2] * h
    th2 = tx * tx + ty * ty + tz * tz
    if co is None:
        co = lie.coefficients_from_sq(th2)
    # Exp(Theta) = I + A K + B K^2 with K^2 = Theta Theta^T - theta^2 I.
    bxy, bxz, byz = co.b * tx * ty, co.b * tx * tz, co.b * ty * tz
    rot = (
        (1.0 + co.b * (tx * tx - th2), bxy - co.a * tz, bxz + co.a * ty),
        (bxy + co.a * tz, 1.0 + co.b * (ty * ty - th2), byz - co.a * tx),
        (bxz - co.a * ty, byz + co.a * tx, 1.0 + co.b * (tz * tz - th2)),
    )
    h2 = h * h
    if method == "forster":
        vel = tuple(a[i] * h for i in range(3))
        pos = tuple(0.5 * a[i] * h2 for i in range(3))
    else:
        ka = (ty * a[2] - tz * a[1], tz * a[0] - tx * a[2], tx * a[1] - ty * a[0])  # K a
        kka = (ty * ka[2] - tz * ka[1], tz * ka[0] - tx * ka[2], tx * ka[1] - ty * ka[0])  # K^2 a
        vel = tuple((a[i] + co.b * ka[i] + co.c * kka[i]) * h for i in range(3))
        pos = tuple((0.5 * a[i] + co.c * ka[i] + co.d * kka[i]) * h2 for i in range(3))
    return _Components(rot, vel, pos, h)


def _compose_components(x: _Components, y: _Components) -> _Components:
    r1, r2 = x.rot, y.rot
    rot = tuple(tuple(r1[i][0] * r2[0][j] + r1[i][1] * r2[1][j] + r1[i][2] * r2[2][j]
                      for j in range(3)) for i in range(3))
    vel = tuple(x.vel[i] + r1[i][0] * y.vel[0] + r1[i][1] * y.vel[1] + r1[i][2] * y.vel[2]
                for i in range(3))
    pos = tuple(x.pos[i] + x.vel[i] * y.t + r1[i][0] * y.pos[0] + r1[i][1] * y.pos[1]
                + r1[i][2] * y.pos[2] for i in range(3))
    return _Components(rot, vel, pos, x.t + y.t)


def increment(gyro, acc, dt, method: str = "accurate") -> Preintegration:
    """Preintegration of one sample held constant over ``dt`` (bias already removed).

    Args:
      gyro: (..., 3) rad/s. acc: (..., 3) m/s^2. dt: (...) s.
      method: "accurate" (rate and specific force constant in the body frame: exact) or
        "forster" (acceleration constant in the world frame: Gamma = I, Lambda = I/2).

    Returns:
      Preintegration with delta_rot = Exp(Theta), delta_vel = Gamma(Theta) a dt,
      delta_pos = Lambda(Theta) a dt^2, delta_t = dt, Theta = gyro dt.
    """
    gyro = jnp.asarray(gyro)
    acc = jnp.asarray(acc, gyro.dtype)
    dt = jnp.broadcast_to(jnp.asarray(dt, gyro.dtype), jnp.broadcast_shapes(gyro.shape[:-1],
                                                                            acc.shape[:-1]))
    comps = _increment_components(tuple(gyro[..., i] for i in range(3)),
                                  tuple(acc[..., i] for i in range(3)), dt, method)
    return _from_components(jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, dt.shape), comps))


def _matvec(m, v):
    return jnp.einsum("...ij,...j->...i", m, v)


def compose(first: Preintegration, second: Preintegration) -> Preintegration:
    """Exact composition of preintegrations over consecutive intervals [i, j] then [j, k].

    .. math::
        \\Delta R_{ik} = \\Delta R_{ij}\\Delta R_{jk},\\;
        \\Delta v_{ik} = \\Delta v_{ij} + \\Delta R_{ij}\\Delta v_{jk},\\;
        \\Delta p_{ik} = \\Delta p_{ij} + \\Delta v_{ij}\\Delta t_{jk}
        + \\Delta R_{ij}\\Delta p_{jk}
    """
    return _from_components(_compose_components(_to_components(first), _to_components(second)))


def step(state: Preintegration, gyro, acc, dt, method: str = "accurate") -> Preintegration:
    """One preintegration step: ``compose(state, increment(gyro, acc, dt, method))``.

    Args:
      state: Preintegration so far. gyro: (..., 3) rad/s, bias removed. acc: (..., 3) m/s^2,
        bias removed. dt: (...) s. method: "accurate" or "forster".
    """
    return compose(state, increment(gyro, acc, dt, method))


# --------------------------------------------------------------------------------------------
# Composition over a sequence


def _packed_samples(gyro, acc, dt, steps: int):
    """Splits (..., N, 3) inputs into 7 rows of shape (steps, M), M = batch * N / steps.

    Row arrays are [gyro x, y, z, acc x, y, z, dt]; entry (k, m) is sample k of the m-th group
    of ``steps`` consecutive samples. Each scan step then reads contiguous vectors of length M.
    """
    m = int(np.prod(gyro.shape[:-1])) // steps
    rows = [jnp.transpose(x.reshape(m, steps, 3)[:, :, i]) for x in (gyro, acc) for i in range(3)]
    return tuple(rows) + (jnp.transpose(dt.reshape(m, steps)),)


def _unpack(x):
    return x[:3], x[3:6], x[6]


def _identity_components(shape, dtype) -> _Components:
    one, zero = jnp.ones(shape, dtype), jnp.zeros(shape, dtype)
    rot = tuple(tuple(one if i == j else zero for j in range(3)) for i in range(3))
    return _Components(rot, (zero,) * 3, (zero,) * 3, zero)


def _scan_packed(packed, method: str, cumulative: bool, unroll: int | bool = 1) -> _Components:
    """Sequential preintegration over axis 0 of packed rows (see :func:`_packed_samples`).

    Each scan step computes the sample's increment and composes it into the carry, so the work
    of a step stays in cache; the carry is 16 arrays of shape (M,).

    The body is rematerialised under differentiation (``jax.checkpoint``): reverse mode keeps
    only the carry of each step and recomputes the increment in the backward scan, instead of
    storing every intermediate of the trigonometric series (about 100 arrays of shape (M,) per
    step): under 160 bytes of temporaries per sample in float32 (tested), which keeps the
    end-to-end PI-Net's train step small (``python -m experiments.benchmark_training --e2e``
    prints its temporaries); the forward pass is unchanged.
    """
    init = _identity_components(packed[0].shape[1:], packed[0].dtype)

    @functools.partial(jax.checkpoint, prevent_cse=False)  # inside a scan, CSE is harmless
    def body(carry, x):
        new = _compose_components(carry, _increment_components(*_unpack(x), method))
        return new, (new if cumulative else None)

    final, states = jax.lax.scan(body, init, packed, unroll=unroll)
    return states if cumulative else final


def _blocked_scan(gyro, acc, dt, method: str, cumulative: bool, block: int = 10,
                  unroll: int | bool = 1) -> _Components:
    """Exact two-level scan: ``block``-sample blocks in parallel, then a scan over the blocks.

    Composition is associative, so this equals the plain sequential scan to rounding while
    running N/block + block sequential steps instead of N (each on many more elements). N is
    padded to a multiple of ``block`` with dt = 0 samples, whose increment is exactly the
    identity. Inputs (M, N, 3), (M, N, 3), (M, N); returns components of shape (M,) or (M, N).
    """
    m, n = dt.shape
    nb = -(-n // block)
    pad = nb * block - n
    if pad:
        gyro = jnp.pad(gyro, ((0, 0), (0, pad), (0, 0)))
        acc = jnp.pad(acc, ((0, 0), (0, pad), (0, 0)))
        dt = jnp.pad(dt, ((0, 0), (0, pad)))
    inner = _scan_packed(_packed_samples(gyro, acc, dt, steps=block), method, cumulative, unroll)
    # block totals, as (nb, m): group index is (window, block) in row-major order
    totals = jax.tree_util.tree_map(lambda x: x[-1] if cumulative else x, inner)
    totals = jax.tree_util.tree_map(lambda x: x.reshape(m, nb).T, totals)

    def body(carry, total):
        return _compose_components(carry, total), carry  # emit the exclusive prefix

    final, prefix = jax.lax.scan(body, _identity_components((m,), dt.dtype), totals)
    if not cumulative:
        return final
    # state at sample k of block j = prefix_j o (cumulative within block j up to k)
    prefix = jax.tree_util.tree_map(lambda x: x.T[None], prefix)  # (1, m, nb)
    inner = jax.tree_util.tree_map(lambda x: x.reshape(block, m, nb), inner)
    states = _compose_components(prefix, inner)  # (block, m, nb)
    return jax.tree_util.tree_map(
        lambda x: jnp.transpose(x, (1, 2, 0)).reshape(m, nb * block)[:, :n], states)


def _compose_matrices(first: Preintegration, second: Preintegration) -> Preintegration:
    """:func:`compose` on (..., 3, 3) arrays with matmul: 4 leaves, for ``associative_scan``."""
    r1, v1, p1, t1 = first
    r2, v2, p2, t2 = second
    return Preintegration(r1 @ r2, v1 + _matvec(r1, v2), p1 + v1 * t2[..., None]
                          + _matvec(r1, p2), t1 + t2)


def _associative(gyro, acc, dt, method: str, cumulative: bool) -> Preintegration:
    """Parallel form: all increments at once, then ``associative_scan`` of the composition."""
    incs = increment(gyro, acc, dt, method)
    states = jax.lax.associative_scan(_compose_matrices, incs, axis=dt.ndim - 1)
    if cumulative:
        return states
    return jax.tree_util.tree_map(lambda x: jnp.take(x, -1, axis=dt.ndim - 1), states)


def preintegrate(
    gyro: jax.typing.ArrayLike,
    acc: jax.typing.ArrayLike,
    dt: jax.typing.ArrayLike,
    *,
    method: str = "accurate",
    gyro_bias: jax.typing.ArrayLike | None = None,
    acc_bias: jax.typing.ArrayLike | None = None,
    cumulative: bool = False,
    algorithm: str = "scan",
    unroll: int | bool = 1,
) -> Preintegration:
    """Preintegrates IMU samples.

    Args:
      gyro: (..., N, 3) measured angular rate (rad/s).
      acc: (..., N, 3) measured specific force (m/s^2, gravity included).
      dt: scalar or (..., N) interval from sample k to sample k+1 (s), > 0.
      method: "accurate" (Henawy et al., exact for body-frame constant inputs) or "forster".
      gyro_bias: optional (..., 3) gyro bias (rad/s), subtracted from every sample.
      acc_bias: optional (..., 3) accelerometer bias (m/s^2).
      cumulative: if True, return every intermediate state, with a sample axis (..., N, ...):
        entry k is the preintegration over samples 0..k (as pypose's IMUPreintegrator).
      algorithm: "scan" (``jax.lax.scan``, sequential) or "associative"
        (``jax.lax.associative_scan``, log-depth, for long sequences and accelerators).
      unroll: ``jax.lax.scan`` unroll of the inner 10-sample scan. ``True`` is ~1.3x faster
        on CPU but compiles ~4x slower (~7x under ``grad``); the default 1 compiles fastest.

    Returns:
      A :class:`Preintegration` with delta_rot (..., 3, 3), delta_vel (..., 3), delta_pos
      (..., 3), delta_t (...) (or with an extra N axis before the last dims if cumulative),
      in the input dtype (result type of gyro, acc, dt). Half-precision inputs (float16,
      bfloat16) and biases are upcast to float32 and integrated in float32; only the results
      are rounded back to the input dtype.

    Raises:
      ValueError: unknown method or algorithm, bad shapes, and (for concrete inputs) NaN/inf
        values or dt <= 0.
    """
    if algorithm not in ("scan", "associative"):
        raise ValueError(f"unknown algorithm {algorithm!r}; expected 'scan' or 'associative'")
    gyro, acc, dt, bg, ba, in_dtype = _prepare(gyro, acc, dt, method, gyro_bias, acc_bias,
                                               upcast_half=True)
    gyro, acc, dt = _subtract_biases(gyro, acc, dt, bg, ba)
    if algorithm == "associative":
        return _cast_tree(_associative(gyro, acc, dt, method, cumulative), in_dtype)
    batch, n = gyro.shape[:-2], gyro.shape[-2]
    flat = _blocked_scan(gyro.reshape(-1, n, 3), acc.reshape(-1, n, 3), dt.reshape(-1, n),
                         method, cumulative, unroll=unroll)
    lead = 2 if cumulative else 1  # (M, N, ...) or (M, ...)
    out_batch = batch + (n,) if cumulative else batch
    return _cast_tree(jax.tree_util.tree_map(lambda x: x.reshape(out_batch + x.shape[lead:]),
                                             _from_components(flat)), in_dtype)


def pi_features(
    gyro: jax.typing.ArrayLike,
    acc: jax.typing.ArrayLike,
    dt: jax.typing.ArrayLike,
    *,
    chunk: int = 10,
    method: str = "accurate",
    algorithm: str = "scan",
    unroll: int | bool = 1,
) -> jax.Array:
    """Preintegrated (PI) features of the paper: one 9-vector per chunk of samples.

    The raw measurements are preintegrated (no bias, no gravity removal) over consecutive,
    non-overlapping chunks of ``chunk`` samples.

    Args:
      gyro: (..., N, 3) rad/s. acc: (..., N, 3) m/s^2. dt: scalar or (..., N) s.
      chunk: samples per feature; N must be a multiple of it.
      method: "accurate" or "forster".
      algorithm: "scan" (one short scan over the chunk, all chunks in parallel; the fast path
        on CPU) or "associative" (``associative_scan`` within each chunk).
      unroll: unroll of the chunk scan; see :func:`preintegrate`.

    Returns:
      (..., N // chunk, 9) features [Log(dR) (rad), dv (m/s), dp (m)] per chunk, in the input
      dtype; half-precision inputs (float16, bfloat16) are computed in float32 and only the
      features are rounded back (see :func:`preintegrate`).
    """
    if not isinstance(chunk, (int, np.integer)) or chunk < 1:
        raise ValueError(f"chunk must be a positive integer; got {chunk!r}")
    gyro, acc, dt, _, _, in_dtype = _prepare(gyro, acc, dt, method, upcast_half=True)
    n = gyro.shape[-2]
    if n % chunk:
        raise ValueError(
            f"the number of samples N={n} is not divisible by chunk={chunk}; trim or pad the "
            "sequence to a multiple of the chunk"
        )
    if algorithm == "associative":
        shape = gyro.shape[:-2] + (n // chunk, chunk)
        pim = _associative(gyro.reshape(shape + (3,)), acc.reshape(shape + (3,)),
                           dt.reshape(shape), method, cumulative=False)
        feats = jnp.concatenate([lie.so3_log(pim.delta_rot), pim.delta_vel, pim.delta_pos], -1)
        return _cast_tree(feats, in_dtype)
    if algorithm != "scan":
        raise ValueError(f"unknown algorithm {algorithm!r}; expected 'scan' or 'associative'")
    # One scan of `chunk` steps over all chunks of all windows at once (M = batch * N / chunk).
    pim = _scan_packed(_packed_samples(gyro, acc, dt, steps=chunk), method, False, unroll)
    feats = jnp.stack(lie.so3_log_components(pim.rot) + pim.vel + pim.pos, axis=-1)
    return _cast_tree(feats.reshape(gyro.shape[:-2] + (n // chunk, 9)), in_dtype)


def predict(state: NavState, pim: Preintegration, gravity=GRAVITY) -> NavState:
    """Gravity-aware prediction of the state at j from the state at i and dR, dv, dp over [i, j].

    .. math::
        R_j = R_i \\Delta R,\\; v_j = v_i + g\\Delta t + R_i \\Delta v,\\;
        p_j = p_i + v_i \\Delta t + \\tfrac12 g \\Delta t^2 + R_i \\Delta p

    Args:
      state: NavState at i (rot (..., 3, 3), vel (..., 3) m/s, pos (..., 3) m).
      pim: Preintegration over [i, j].
      gravity: (3,) world-frame gravity (m/s^2); default z-up standard gravity.
    """
    g = jnp.asarray(gravity, pim.delta_vel.dtype)
    t = pim.delta_t[..., None]
    return NavState(
        rot=state.rot @ pim.delta_rot,
        vel=state.vel + g * t + _matvec(state.rot, pim.delta_vel),
        pos=state.pos + state.vel * t + 0.5 * g * t * t + _matvec(state.rot, pim.delta_pos),
    )
