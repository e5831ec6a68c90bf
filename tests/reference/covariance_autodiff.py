"""Autodiff reference of the covariance propagation: each step linearised by ``jax.jacfwd``.

:func:`preintegrate_covariance_autodiff` is :func:`pidio_jax.covariance.preintegrate_covariance`
with the per-sample Jacobians A (9x9, state) and B (9x6, noise) obtained by differentiating
:func:`pidio_jax.preintegration.step` at the nominal state instead of the closed forms; the
input preparation (dtype, biases, noise densities) is the library's.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from pidio_jax import lie
from pidio_jax.covariance import _error, _prepare_covariance
from pidio_jax.preintegration import Preintegration, identity, step


def _perturb(state: Preintegration, delta) -> Preintegration:
    """Right perturbation of the rotation, additive on velocity and position; delta (9,)."""
    return Preintegration(
        state.delta_rot @ lie.so3_exp(delta[:3]),
        state.delta_vel + delta[3:6],
        state.delta_pos + delta[6:9],
        state.delta_t,
    )


def covariance_single_autodiff(gyro, acc, dt, gyro_noise_density, acc_noise_density, method):
    """One window: gyro, acc (N, 3), dt (N,), noise densities (3,); returns (Preintegration,
    covariance (9, 9)) propagated as Sigma <- A Sigma A^T + B Q B^T with autodiff A, B."""
    dtype = gyro.dtype
    zero9 = jnp.zeros(9, dtype)
    zero6 = jnp.zeros(6, dtype)

    def body(carry, sample):
        state, cov = carry
        w, a, h = sample
        nominal = step(state, w, a, h, method)

        def f(delta, eta):
            return _error(nominal, step(_perturb(state, delta), w - eta[:3], a - eta[3:], h,
                                        method))

        jac_x, jac_n = jax.jacfwd(f, argnums=(0, 1))(zero9, zero6)
        q = jnp.concatenate([jnp.broadcast_to(gyro_noise_density, (3,)),
                             jnp.broadcast_to(acc_noise_density, (3,))]) / h
        cov = jac_x @ cov @ jac_x.T + (jac_n * q) @ jac_n.T
        return (nominal, cov), None

    init = (identity((), dtype), jnp.zeros((9, 9), dtype))
    (final, cov), _ = jax.lax.scan(body, init, (gyro, acc, dt))
    return final, cov


def preintegrate_covariance_autodiff(
    gyro, acc, dt, *, gyro_noise_density, acc_noise_density, method: str = "accurate",
    gyro_bias=None, acc_bias=None,
) -> tuple[Preintegration, jax.Array]:
    """:func:`pidio_jax.covariance.preintegrate_covariance` with ``jax.jacfwd`` Jacobians of
    each step; same arguments and returns.

    About 30-100x slower; the oracle the closed-form Jacobians are tested against.
    """
    gyro, acc, dt, qg, qa = _prepare_covariance(gyro, acc, dt, method, gyro_bias, acc_bias,
                                                gyro_noise_density, acc_noise_density)
    fn = functools.partial(covariance_single_autodiff, gyro_noise_density=qg,
                           acc_noise_density=qa, method=method)
    batch = gyro.shape[:-2]
    flat = lambda x: x.reshape((-1,) + x.shape[len(batch):])  # noqa: E731
    pim, cov = jax.vmap(fn)(flat(gyro), flat(acc), flat(dt))
    unflat = lambda x: x.reshape(batch + x.shape[1:])  # noqa: E731
    return jax.tree_util.tree_map(unflat, pim), unflat(cov)
