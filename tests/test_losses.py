"""Tests for pidio_jax.losses against independent references (scipy expm/logm, finite diffs)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from pidio_jax import losses
from pidio_jax.lie import se3_exp, se3_log

# Compilation dominates the run time of these tests, so every test goes through one jitted
# function at one batch shape (B, S) = (2, 3): two compilations in all (float32, float64).
B, S = 2, 3


@jax.jit
def _evaluate(xi, target, sigma_inv):
    """(Phi (B, S, 6), loss (), d loss / d xi (B, S, 6))."""
    loss, grad = jax.value_and_grad(losses.geodesic_loss)(xi, target, sigma_inv)
    return losses.se3_geodesic_error(xi, target), loss, grad


def _error(xi, target):
    return _evaluate(xi, target, np.eye(6, dtype=np.asarray(target).dtype))[0]


def _value_and_grad(xi, target, sigma_inv):
    return _evaluate(xi, target, sigma_inv)[1:]


@pytest.fixture
def x64():
    """Runs a test with 64-bit JAX types and restores the previous setting afterwards."""
    with jax.enable_x64(True):
        yield


def _hat6(xi: np.ndarray) -> np.ndarray:
    """4x4 twist matrix of xi = [rho, phi] (numpy, independent of pidio_jax.lie)."""
    rho, phi = xi[:3], xi[3:]
    m = np.zeros((4, 4))
    m[:3, :3] = [[0.0, -phi[2], phi[1]], [phi[2], 0.0, -phi[0]], [-phi[1], phi[0], 0.0]]
    m[:3, 3] = rho
    return m


def _reference_error(xi: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Phi = vee(logm(inv(target) @ expm(hat6(xi)))) for one (6,), (4, 4) pair, in float64."""
    m = scipy.linalg.logm(np.linalg.inv(target) @ scipy.linalg.expm(_hat6(xi)))
    m = np.real(m)
    return np.array([m[0, 3], m[1, 3], m[2, 3], m[2, 1], m[0, 2], m[1, 0]])


def _random_targets(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Random rigid transforms (rotation angle < 1.8 rad) built with scipy expm."""
    xi = rng.uniform(-1.0, 1.0, shape + (6,))
    out = np.empty(shape + (4, 4))
    for idx in np.ndindex(*shape):
        out[idx] = scipy.linalg.expm(_hat6(xi[idx]))
    return out


def _random_sigma_inv(rng: np.random.Generator) -> np.ndarray:
    a = rng.normal(size=(6, 6))
    return a @ a.T + 6.0 * np.eye(6)


def _numpy_loss(phi: np.ndarray, sigma_inv: np.ndarray) -> float:
    """Mean over windows of the sum over steps of phi^T sigma_inv phi, plain numpy loops."""
    per_window = [sum(p @ sigma_inv @ p for p in window) for window in phi]
    return float(np.mean(per_window))


def _mixed_case(seed: int):
    """(B, S) targets and twists: window 0 far from the target, window 1 within ~1e-3 of it."""
    rng = np.random.default_rng(seed)
    target = _random_targets(rng, (B, S))
    xi = rng.uniform(-1.0, 1.0, (B, S, 6))
    xi[1] = _log_reference(target[1]) + rng.uniform(-1e-3, 1e-3, (S, 6))
    return xi, target, _random_sigma_inv(rng)


def _log_reference(t: np.ndarray) -> np.ndarray:
    """se(3) vectors of (..., 4, 4) transforms via scipy logm."""
    out = np.empty(t.shape[:-2] + (6,))
    for idx in np.ndindex(*t.shape[:-2]):
        out[idx] = _reference_error(np.zeros(6), np.linalg.inv(t[idx]))
    return out


@pytest.mark.slow
def test_zero_at_log_of_target(x64):
    rng = np.random.default_rng(0)
    target = _random_targets(rng, (B, S))
    xi = np.asarray(se3_log(target))
    phi = _error(xi, target)
    assert phi.dtype == jnp.float64
    np.testing.assert_allclose(phi, 0.0, atol=1e-12)
    loss, _ = _value_and_grad(xi, target, _random_sigma_inv(rng))
    assert abs(float(loss)) < 1e-20


@pytest.mark.slow
def test_zero_at_log_of_target_float32():
    rng = np.random.default_rng(1)
    target = _random_targets(rng, (B, S)).astype(np.float32)
    phi = _error(se3_log(target), target)
    assert phi.dtype == jnp.float32
    # Exp/Log round trip of O(1) twists: a few float32 ulps per matrix product.
    np.testing.assert_allclose(phi, 0.0, atol=2e-6)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("scale", [1e-7, 1e-2, 1.0])
def test_error_matches_scipy_logm(x64, seed, scale):
    """Phi against vee(logm(inv(target) @ expm(hat6(xi)))), for |Phi| from 1e-7 to ~2."""
    rng = np.random.default_rng(seed)
    target = _random_targets(rng, (B, S))
    xi = rng.uniform(-1.0, 1.0, (B, S, 6)) * scale
    if scale < 1.0:
        xi = _log_reference(target) + xi
    phi = np.asarray(_error(xi, target))
    for idx in np.ndindex(B, S):
        np.testing.assert_allclose(phi[idx], _reference_error(xi[idx], target[idx]), atol=1e-10)


@pytest.mark.slow  # over 2 CPU-s (the fast tier's budget)
def test_error_float32_close_to_reference():
    rng = np.random.default_rng(2)
    target = _random_targets(rng, (B, S))
    xi = rng.uniform(-1.0, 1.0, (B, S, 6))
    phi = np.asarray(_error(xi.astype(np.float32), target.astype(np.float32)))
    ref = np.stack([_reference_error(xi[i], target[i]) for i in np.ndindex(B, S)])
    # float32 inputs are rounded (~6e-8 relative) and O(1) twists pass through ~10 products.
    np.testing.assert_allclose(phi.reshape(-1, 6), ref, atol=5e-5)


@pytest.mark.parametrize("batch_shape", [(), (1,), (3, 1, 2, 1)])
def test_error_broadcasts_over_batch_shapes(batch_shape):
    out = jax.eval_shape(
        losses.se3_geodesic_error,
        jax.ShapeDtypeStruct(batch_shape + (6,), jnp.float32),
        jax.ShapeDtypeStruct(batch_shape + (4, 4), jnp.float32),
    )
    assert out.shape == batch_shape + (6,)
    # A single target broadcasts against a batch of twists.
    out = jax.eval_shape(
        losses.se3_geodesic_error,
        jax.ShapeDtypeStruct(batch_shape + (6,), jnp.float32),
        jax.ShapeDtypeStruct((4, 4), jnp.float32),
    )
    assert out.shape == batch_shape + (6,)
    out = jax.eval_shape(
        losses.mahalanobis,
        jax.ShapeDtypeStruct(batch_shape + (6,), jnp.float32),
        jax.ShapeDtypeStruct((6, 6), jnp.float32),
    )
    assert out.shape == batch_shape


def test_translation_part_uses_true_se3_log(x64):
    """With rotation, Phi's rho is J_l(phi)^-1 t, not the raw translation (so(3) x R^3)."""
    xi = np.tile([1.0, 0.0, 0.0, 0.0, 0.0, 1.0], (B, S, 1))  # screw motion about z
    target = np.broadcast_to(np.eye(4), (B, S, 4, 4))
    phi = np.asarray(_error(xi, target))
    np.testing.assert_allclose(phi, xi, atol=1e-12)
    raw_translation = np.asarray(se3_exp(xi[0, 0]))[:3, 3]
    assert np.abs(raw_translation - xi[0, 0, :3]).max() > 0.1


def test_mahalanobis_matches_numpy():
    rng = np.random.default_rng(3)
    phi = rng.normal(size=(4, 7, 6))
    sigma_inv = _random_sigma_inv(rng)
    with jax.enable_x64(True):
        got = np.asarray(losses.mahalanobis(phi, sigma_inv))
    want = np.array([[p @ sigma_inv @ p for p in row] for row in phi])
    np.testing.assert_allclose(got, want, rtol=1e-12)
    assert got.shape == (4, 7)


def test_loss_is_batch_mean_of_step_sum(x64):
    xi, target, sigma_inv = _mixed_case(4)
    loss, _ = _value_and_grad(xi, target, sigma_inv)
    ref_phi = np.stack([_reference_error(xi[i], target[i]) for i in np.ndindex(B, S)])
    want = _numpy_loss(ref_phi.reshape(B, S, 6), sigma_inv)
    np.testing.assert_allclose(float(loss), want, rtol=1e-9)


@pytest.mark.parametrize("seed", [5, 6])
def test_gradient_matches_central_differences(x64, seed):
    """Reverse-mode gradient vs central differences, far from and near the target."""
    xi, target, sigma_inv = _mixed_case(seed)
    _, grad = _value_and_grad(xi, target, sigma_inv)
    grad = np.asarray(grad)

    def step_terms(x):
        phi = np.asarray(_error(x, target))
        return np.einsum("bsi,ij,bsj->bs", phi, sigma_inv, phi) / B

    # xi[b, s] enters only the (b, s) term of the loss: difference that term alone, so the
    # rounding error scales with that term, not with the whole loss.
    h = 1e-6
    fd = np.zeros_like(xi)
    for idx in np.ndindex(*xi.shape):
        e = np.zeros_like(xi)
        e[idx] = h
        step = idx[:2]
        fd[idx] = (step_terms(xi + e)[step] - step_terms(xi - e)[step]) / (2 * h)
    # Central differences: truncation O(h^2) ~ 1e-11; rounding ~ eps * term / h, below 1e-9
    # for the near-target window whose terms are ~1e-5.
    np.testing.assert_allclose(grad, fd, rtol=1e-6, atol=1e-9)
    # The near-target window really is near (|grad| ~ |Phi| ~ 1e-3), so its check is not vacuous.
    assert 1e-5 < np.abs(grad[1]).max() < 1e-1


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_gradient_finite_at_identity(dtype):
    with jax.enable_x64(dtype == "float64"):
        xi = jnp.zeros((B, S, 6), dtype)
        target = jnp.broadcast_to(jnp.eye(4, dtype=dtype), (B, S, 4, 4))
        sigma_inv = jnp.eye(6, dtype=dtype)
        loss, grad = _value_and_grad(xi, target, sigma_inv)
        assert grad.dtype == jnp.dtype(dtype)
        assert float(loss) == 0.0
        # A NaN anywhere in the backward pass of Log would survive the multiplication by Phi = 0.
        assert np.all(np.isfinite(np.asarray(grad)))
        np.testing.assert_array_equal(grad, 0.0)


def test_shape_errors():
    with pytest.raises(ValueError, match="xi"):
        losses.geodesic_loss(np.zeros((3, 6)), np.zeros((3, 4, 4)), np.eye(6))
    with pytest.raises(ValueError, match="target"):
        losses.geodesic_loss(np.zeros((2, 3, 6)), np.zeros((2, 4, 4, 4)), np.eye(6))
    with pytest.raises(ValueError, match="sigma_inv"):
        losses.geodesic_loss(np.zeros((2, 3, 6)), np.zeros((2, 3, 4, 4)), np.eye(3))


def test_regularized_covariance_floors_each_block():
    rng = np.random.default_rng(0)
    # near-singular label covariance like the driving domain's (std 0.6 m forward, 1e-4 m lateral)
    std = np.array([0.6, 1e-4, 7e-3, 9e-4, 6e-4, 1.2e-2])
    x = rng.normal(size=(5000, 6)) * std
    sigma = np.cov(x, rowvar=False)
    same = losses.regularized_covariance(sigma, 0.0)
    guard = 1e-9 * np.trace(sigma) / 6 * np.eye(6)  # the singularity guard only
    np.testing.assert_allclose(same, sigma + guard, rtol=1e-12, atol=0)
    reg = losses.regularized_covariance(sigma, 0.1)
    assert np.allclose(reg, reg.T)
    d = np.diag(reg)
    assert np.all(d[:3] >= 0.1 * np.trace(sigma[:3, :3]) / 3)
    assert np.all(d[3:] >= 0.1 * np.trace(sigma[3:, 3:]) / 3)
    # within each block (one unit) the condition number is at most 1 + 3 / floor
    for blk in (slice(0, 3), slice(3, 6)):
        assert np.linalg.cond(reg[blk, blk]) <= 1 + 3 / 0.1
        assert np.linalg.cond(sigma[blk, blk]) > 300


@pytest.mark.slow
def test_rotation_consistency_is_the_rotation_block_mahalanobis_of_the_residual(x64):
    """Hand-built: label rotations R* = Exp(phi) Exp(delta) with known delta, so the residual
    Log(Exp(phi)^T R*) is delta; the value is sum_s delta^T S delta averaged over windows with
    S the rotation block of sigma_inv, and a label's translation does not enter."""
    from pidio_jax.lie import so3_exp

    rng = np.random.default_rng(3)
    phi = rng.normal(0, 0.3, (2, 4, 3))
    delta = rng.normal(0, 0.01, (2, 4, 3))
    target = np.zeros((2, 4, 4, 4))
    target[..., :3, :3] = np.asarray(so3_exp(phi)) @ np.asarray(so3_exp(delta))
    target[..., :3, 3] = rng.normal(0, 5.0, (2, 4, 3))
    target[..., 3, 3] = 1.0
    a = rng.normal(size=(6, 6))
    sigma_inv = a @ a.T + np.eye(6)
    s = sigma_inv[3:, 3:]
    expected = np.mean(np.einsum("bsi,ij,bsj->bs", delta, s, delta).sum(-1))
    got = losses.rotation_consistency(phi, target, sigma_inv)
    np.testing.assert_allclose(float(got), expected, rtol=1e-9)
    with pytest.raises(ValueError, match="phi must be"):
        losses.rotation_consistency(phi[..., :2], target, sigma_inv)


def test_velocity_consistency_is_the_mahalanobis_of_the_residual(x64):
    """Hand-built: targets = features - delta with known delta, so the value is
    sum_s delta^T M delta averaged over windows, and 0 for targets equal to the features."""
    rng = np.random.default_rng(4)
    feats = rng.normal(0, 1.0, (3, 5, 6))
    delta = rng.normal(0, 0.01, (3, 5, 6))
    a = rng.normal(size=(6, 6))
    metric = a @ a.T + np.eye(6)
    expected = np.mean(np.einsum("bsi,ij,bsj->bs", delta, metric, delta).sum(-1))
    got = losses.velocity_consistency(feats, feats - delta, metric)
    np.testing.assert_allclose(float(got), expected, rtol=1e-9)
    assert float(losses.velocity_consistency(feats, feats, metric)) == 0.0
    with pytest.raises(ValueError, match="dvdp and target must be"):
        losses.velocity_consistency(feats[..., :3], feats[..., :3], metric)
    with pytest.raises(ValueError, match="metric"):
        losses.velocity_consistency(feats, feats, metric[:3, :3])


class _Stop(Exception):
    pass


@pytest.mark.slow
def test_trainer_weights_the_loss_by_the_inverse_label_covariance(monkeypatch, data_cache,
                                                                  tmp_path):
    """The weighting matrix the trainer hands to its steps is Σ⁻¹ of the regularised label
    covariance Σ it computes (not Σ): their product is the identity. The run stops at the
    steps' construction, before any training."""
    from experiments.configs import synthetic_driving
    from pidio_jax import steps, training

    seen = {}
    real_reg = losses.regularized_covariance

    def regularized(sigma, floor):
        seen["sigma"] = real_reg(sigma, floor)
        return seen["sigma"]

    def make_steps(graphdef, sigma_inv, *args, **kwargs):
        seen["sigma_inv"] = np.asarray(sigma_inv, np.float64)
        raise _Stop

    monkeypatch.setattr(losses, "regularized_covariance", regularized)
    monkeypatch.setattr(steps, "make_steps", make_steps)
    c = synthetic_driving.get_config("accurate,quick")
    c.data.size, c.data.cache_dir = "small", data_cache
    c.model.hidden, c.model.fc_features = 16, (16,)
    c.batch_size, c.max_train_windows, c.max_val_windows = 16, 64, 16
    with pytest.raises(_Stop):
        training.train_and_evaluate(c, str(tmp_path / "wd"))
    sigma, sigma_inv = seen["sigma"], seen["sigma_inv"]
    assert sigma.shape == sigma_inv.shape == (6, 6)
    # float32 Σ⁻¹ of a Σ with condition number up to ~1e3-1e7: relative to its scale
    np.testing.assert_allclose(sigma_inv, np.linalg.inv(sigma), rtol=1e-5,
                               atol=1e-6 * np.abs(np.linalg.inv(sigma)).max())


# ------------------------------------------------------------------- the likelihood loss


def test_gaussian_nll_is_scipy_logpdf_without_its_constant(x64):
    """½ Φᵀ Σ⁻¹ Φ + ½ log det Σ = -log N(Φ; 0, Σ) - 3 log 2π for Σ = diag(σ²)."""
    import scipy.stats

    rng = np.random.default_rng(0)
    phi = rng.normal(0, 0.05, (4, 5, 6))
    log_sigma = rng.uniform(-6, 1, (4, 5, 6))
    got = np.asarray(losses.gaussian_nll(jnp.asarray(phi), jnp.asarray(log_sigma)))
    assert got.shape == (4, 5) and got.dtype == np.float64
    ref = np.empty((4, 5))
    for i in range(4):
        for j in range(5):
            cov = np.diag(np.exp(2 * log_sigma[i, j]))
            ref[i, j] = (-scipy.stats.multivariate_normal(np.zeros(6), cov).logpdf(phi[i, j])
                         - 3 * np.log(2 * np.pi))
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
    # one log σ for every step broadcasts
    np.testing.assert_allclose(
        np.asarray(losses.gaussian_nll(jnp.asarray(phi), jnp.asarray(log_sigma[0, 0]))),
        [[-scipy.stats.multivariate_normal(np.zeros(6), np.diag(np.exp(2 * log_sigma[0, 0])))
          .logpdf(phi[i, j]) - 3 * np.log(2 * np.pi) for j in range(5)] for i in range(4)],
        rtol=1e-12)


@pytest.mark.slow
def test_nll_loss_gradients_match_finite_differences(x64):
    """The reduced loss (mean over windows of the sum over steps) and its gradients with
    respect to ξ and log σ, through the SE(3) logarithm, against central differences."""
    rng = np.random.default_rng(1)
    xi = rng.normal(0, 0.2, (B, S, 6))
    target = np.asarray(se3_exp(jnp.asarray(xi + rng.normal(0, 0.05, xi.shape))))
    log_sigma = rng.uniform(-3, -1, (B, S, 6))
    f = jax.jit(losses.nll_loss)
    value = float(f(xi, log_sigma, target))
    phi = np.asarray(losses.se3_geodesic_error(jnp.asarray(xi), jnp.asarray(target)))
    np.testing.assert_allclose(value, np.sum(0.5 * (phi / np.exp(log_sigma)) ** 2
                                             + log_sigma) / B, rtol=1e-12)
    g_xi, g_ls = jax.jit(jax.grad(losses.nll_loss, argnums=(0, 1)))(xi, log_sigma, target)
    h = 1e-6
    for arg, grad in ((0, np.asarray(g_xi)), (1, np.asarray(g_ls))):
        fd = np.zeros((B, S, 6))
        for idx in np.ndindex(B, S, 6):
            args = [xi.copy(), log_sigma.copy()]
            args[arg][idx] += h
            up = float(f(*args, target))
            args[arg][idx] -= 2 * h
            fd[idx] = (up - float(f(*args, target))) / (2 * h)
        np.testing.assert_allclose(grad, fd, rtol=1e-6, atol=1e-8)


def test_nll_loss_shapes_are_checked():
    xi = np.zeros((B, S, 6), np.float32)
    target = np.broadcast_to(np.eye(4, dtype=np.float32), (B, S, 4, 4))
    with pytest.raises(ValueError, match="log_sigma"):
        losses.nll_loss(xi, np.zeros((B, S, 3), np.float32), target)
    with pytest.raises(ValueError, match="target"):
        losses.nll_loss(xi, xi, target[:, :1])
