"""One training step (pidio_jax.steps): ``train_step(state, batch)`` on a named batch, the
gathered step of the loop, and an extension's state, loss terms and results."""

import functools
import os

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from flax import nnx

from experiments.configs import synthetic_driving
from pidio_jax import lie, losses, models, steps, training
from pidio_jax.errors import ConfigError

W, S = 8, 4
_se3_exp = jax.jit(lie.se3_exp)  # the labels of every problem: one program


def _problem(seed=0):
    """A tiny PI-Net without dropout, 8 windows of S = 4 steps, labels exp of random twists."""
    model = models.IONet("accurate", hidden=8, fc_features=(8,), dropout=0.0, window=40,
                         chunk=10, rngs=nnx.Rngs(params=seed))
    graphdef, params, other = nnx.split(model, nnx.Param, ...)
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(W, S, 9)).astype(np.float32)
    y = np.asarray(_se3_exp(jnp.asarray(rng.normal(scale=0.1, size=(W, S, 6)), jnp.float32)))
    return graphdef, params, other, x, y, np.eye(6, dtype=np.float32)


#: The optimizer of the shared steps below.
_ADAM = optax.adam(1e-2)


@functools.cache
def _adam_steps():
    """One :func:`steps.make_steps` (Adam 1e-2, the features layout of the problems' streams)
    for the tests whose property holds for any optimizer: each step compiles once for the
    module (every problem has the same model structure and shapes, other parameters)."""
    graphdef, _, _, _, _, sigma_inv = _problem()
    return steps.make_steps(graphdef, sigma_inv, _ADAM, layout=steps.Layout("features", 40, S))


@functools.cache
def _reference():
    """jit(value_and_grad) of the geodesic loss of a problem's model on windows (x, y), written
    out here (the model's output, the loss of the paper): one program for the tests that
    check a step against it."""
    graphdef, _, _, _, _, sigma_inv = _problem()

    def loss(params, other, x, y):
        out = nnx.merge(graphdef, params, other)(x, deterministic=True)
        return losses.geodesic_loss(out, y, sigma_inv)

    return jax.jit(jax.value_and_grad(loss))


def _state(params, other, tx, own=None, step=0):
    """The state as the training loop holds it: every leaf replicated on the mesh, so the
    state a step returns has the same layout as the one it took (one compile per step)."""
    trained = {"model": params, **(own or {})}
    repl = jax.sharding.NamedSharding(steps.make_mesh(), jax.sharding.PartitionSpec())
    return jax.device_put(steps.TrainState(np.uint32(step), trained, tx.init(trained),
                                           jax.random.key(0), other), repl)


@pytest.mark.slow  # over 2 CPU-s (the fast tier's budget)
def test_train_step_is_one_sgd_step_on_the_geodesic_loss_of_the_named_batch():
    graphdef, params, other, x, y, sigma_inv = _problem()
    lr = 0.05
    fns = steps.make_steps(graphdef, sigma_inv, optax.sgd(lr))
    rows = np.array([3, 1, 6, 0])
    state = _state(params, other, optax.sgd(lr))
    new, loss, gnorm = fns.train_step(state, steps.Batch(x[rows], y[rows], {}))

    want_loss, grads = _reference()(params, other, x[rows], y[rows])
    np.testing.assert_allclose(loss, want_loss, rtol=1e-6)
    flat_g = jnp.concatenate([g.ravel() for g in jax.tree.leaves(grads)])
    np.testing.assert_allclose(gnorm, jnp.linalg.norm(flat_g), rtol=1e-5)
    for got, p, g in zip(jax.tree.leaves(new.params["model"]), jax.tree.leaves(params),
                         jax.tree.leaves(grads), strict=True):
        np.testing.assert_allclose(got, p - lr * g, rtol=1e-5, atol=1e-7)
    assert int(new.step) == 1 and int(state.step) == 0


@pytest.mark.slow  # over 2 CPU-s (the fast tier's budget)
def test_the_gathered_step_is_the_step_on_the_indexed_windows():
    _, params, other, x, y, _ = _problem(1)
    tx, fns = _ADAM, _adam_steps()
    epoch_idx = np.array([[5, 2, 7, 0], [1, 3, 4, 6]], np.int32)
    state = _state(params, other, tx)
    # the windows' steps as chunks 0 .. W S - 1 (window w holds chunks w S .. w S + S - 1)
    streams = steps.Streams(
        imu=None, dt=None, features=x.reshape(W * S, 9), label_se3=y.reshape(W * S, 4, 4),
        gstart=np.zeros(W, np.int32), chunks=(S * np.arange(W)).astype(np.int32),
        chunk_step=np.int32(1), chunk_extras={"c": x[..., 0].reshape(W * S)},
        window_extras={"w": np.arange(W, dtype=np.float32)})
    for b in range(2):
        got = fns.train_step_at(state, streams, epoch_idx, np.int32(b))
        rows = epoch_idx[b]
        want = fns.train_step(state, steps.Batch(x[rows], y[rows], {"w": rows.astype(np.float32),
                                                                    "c": x[rows, :, 0]}))
        np.testing.assert_array_equal(got[1], want[1])
        for a, c in zip(jax.tree.leaves(got[0]), jax.tree.leaves(want[0]), strict=True):
            np.testing.assert_array_equal(jax.random.key_data(a) if jnp.issubdtype(
                a.dtype, jax.dtypes.prng_key) else a, jax.random.key_data(c) if jnp.issubdtype(
                c.dtype, jax.dtypes.prng_key) else c)
    # a batch of other windows is another step
    other_rows = np.array([0, 1, 2, 3])
    moved = fns.train_step(state, steps.Batch(x[other_rows], y[other_rows], {}))
    assert float(moved[1]) != float(fns.train_step_at(state, streams, epoch_idx,
                                                      np.int32(0))[1])
    # the validation loss of gathered windows is the loss of those windows
    np.testing.assert_array_equal(fns.eval_step_at(state, streams, epoch_idx[1]),
                                  fns.eval_step(state, x[epoch_idx[1]], y[epoch_idx[1]]))


class _Toy:
    """An extension with one trained scalar, a loss term (scale - 3)^2 and a result."""

    def __init__(self):
        self.seen_extras = None

    def setup(self, context):
        del context
        return {"toy": {"scale": jnp.ones((), jnp.float32)}}, {"w": np.arange(W)}, {}

    def forward(self, model, params, batch, key):
        self.seen_extras = batch.extras["w"].shape
        xi = model(batch.x, deterministic=False, rngs=key)
        return xi, ((params["toy"]["scale"] - 3.0) ** 2,)

    def optimizer(self, tx):
        return tx

    def results(self, params):
        return {"toy_scale": float(params["toy"]["scale"])}


@pytest.mark.slow  # over 2 CPU-s (the fast tier's budget)
def test_an_extension_trains_its_own_state_with_its_loss_terms():
    graphdef, params, other, x, y, sigma_inv = _problem(2)
    lr = 0.1
    toy = _Toy()
    own, extras, _ = toy.setup(None)
    fns = steps.make_steps(graphdef, sigma_inv, optax.sgd(lr), extension=toy)
    state = _state(params, other, optax.sgd(lr), own)
    rows = np.arange(4)
    new, loss, _ = fns.train_step(state, steps.Batch(x[rows], y[rows],
                                                     {"w": extras["w"][rows]}))
    # the geodesic loss of the batch: the plain step's loss (before its update, whatever the
    # optimizer: the shared Adam steps)
    _, geodesic, _ = _adam_steps().train_step(_state(params, other, _ADAM),
                                              steps.Batch(x[rows], y[rows], {}))
    np.testing.assert_allclose(loss, geodesic + 4.0, rtol=1e-6)  # (1 - 3)^2 on top
    # d/ds (s - 3)^2 = -4 at s = 1: one sgd step moves it to 1 + 4 lr
    np.testing.assert_allclose(new.params["toy"]["scale"], 1.0 + 4 * lr, rtol=1e-6)
    assert toy.seen_extras == (4,) and toy.results(new.params) == {"toy_scale": pytest.approx(1.4)}


def test_an_end_to_end_config_without_its_extension_is_one_line_naming_it(tmp_path):
    c = synthetic_driving.get_config("accurate,e2e,quick")
    with pytest.raises(ConfigError) as e:
        training.train_and_evaluate(c, str(tmp_path / "w"))
    msg = str(e.value)
    assert "\n" not in msg and "extension=pidio_jax.calibration.extension_for(config)" in msg
    assert not os.path.exists(tmp_path / "w")  # refused before the workdir is made


@pytest.mark.slow  # over 2 CPU-s (the fast tier's budget)
def test_the_optimizer_state_advances_with_each_step():
    """Two Adam steps on one batch equal optax's Adam applied twice by hand (its moments and
    count carried from the first step into the second)."""
    graphdef, params, other, x, y, sigma_inv = _problem(3)
    tx, fns = _ADAM, _adam_steps()  # the shared steps
    rows = np.array([2, 5, 7, 1])
    batch = steps.Batch(x[rows], y[rows], {})

    @jax.jit
    def adam(p, opt_state, grads):  # optax's Adam, applied by hand to the reference gradient
        updates, opt_state = tx.update(grads, opt_state, p)
        return optax.apply_updates(p, updates), opt_state

    def by_hand(p, opt_state):
        _, grads = _reference()(p["model"], other, x[rows], y[rows])
        return adam(p, opt_state, {"model": grads})

    state = _state(params, other, tx)
    want_params, want_opt = {"model": params}, tx.init({"model": params})
    for _ in range(2):
        state, _, _ = fns.train_step(state, batch)
        want_params, want_opt = by_hand(want_params, want_opt)
    assert int(state.step) == 2
    assert int(state.opt_state[0].count) == 2  # ScaleByAdamState of the chain's first part
    for got, want in zip(jax.tree.leaves(state.params), jax.tree.leaves(want_params),
                         strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-7)


@pytest.mark.slow  # over 2 CPU-s (the fast tier's budget)
def test_the_dropout_key_of_a_step_is_the_base_key_folded_in_with_the_step():
    """With dropout on, the loss of a step at ``step`` k is the loss under the dropout key
    ``fold_in(rng, k)``: other steps draw other masks (other losses) from the same state."""
    model = models.IONet("accurate", hidden=8, fc_features=(8,), dropout=0.5, window=40,
                         chunk=10, rngs=nnx.Rngs(params=4))
    graphdef, params, other = nnx.split(model, nnx.Param, ...)
    _, _, _, x, y, sigma_inv = _problem(4)
    tx = optax.sgd(0.0)
    fns = steps.make_steps(graphdef, sigma_inv, tx)
    rows = np.arange(4)
    base = _state(params, other, tx)
    got = {}
    reference = jax.jit(lambda key: losses.geodesic_loss(nnx.merge(graphdef, params, other)(
        jnp.asarray(x[rows]), deterministic=False, rngs=key), y[rows], sigma_inv))
    for k in (0, 1, 5):
        _, loss, _ = fns.train_step(_state(params, other, tx, step=k),
                                    steps.Batch(x[rows], y[rows], {}))
        np.testing.assert_allclose(loss, reference(jax.random.fold_in(base.rng, k)), rtol=1e-6)
        got[k] = float(loss)
    assert len(set(got.values())) == 3, got


@pytest.mark.slow  # over 2 CPU-s (the fast tier's budget)
def test_evaluate_loss_is_the_mean_over_windows_with_a_smaller_last_batch():
    """7 of 8 windows in batches of 4 (4 + 3): the mean of the 7 per-window geodesic
    losses, each computed alone, not the mean of the two batch means (the shared steps: the
    gathered evaluation of 4 windows is test_the_gathered_step_is_the_step_on_the_indexed_
    windows' program)."""
    _, params, other, x, y, _ = _problem(5)
    fns = _adam_steps()
    state = _state(params, other, _ADAM)
    streams = steps.Streams(
        imu=None, dt=None, features=x.reshape(W * S, 9), label_se3=y.reshape(W * S, 4, 4),
        gstart=np.zeros(W, np.int32), chunks=(S * np.arange(W)).astype(np.int32),
        chunk_step=np.int32(1), chunk_extras={}, window_extras={})
    per_window = [float(fns.eval_step(state, x[k : k + 1], y[k : k + 1])) for k in range(7)]
    got = steps.evaluate_loss(fns.eval_step_at, state, streams, 7, 4)
    np.testing.assert_allclose(got, np.mean(per_window), rtol=1e-6)
    batch_means = [np.mean(per_window[a : a + 4]) for a in (0, 4)]
    assert abs(np.mean(batch_means) - np.mean(per_window)) > 1e-3 * np.mean(per_window)

_geodesic_error = jax.jit(losses.se3_geodesic_error)


@pytest.mark.slow  # compiles a train step
def test_nll_loss_follows_its_geodesic_warmup():
    """``loss="nll"``: the geodesic loss (the head untouched) before ``nll_start_step``, then
    ½ Φᵀ Σ⁻¹ Φ + ½ log det Σ of the predicted diagonal Σ, written out here in numpy."""
    model = models.IONet("accurate", hidden=8, fc_features=(8,), dropout=0.0, window=40,
                         chunk=10, uncertainty="diagonal", rngs=nnx.Rngs(params=0))
    graphdef, params, other = nnx.split(model, nnx.Param, ...)
    _, _, _, x, y, sigma_inv = _problem()
    lr = 0.05
    fns = steps.make_steps(graphdef, sigma_inv, optax.sgd(lr), loss="nll", nll_start_step=2)
    state = _state(params, other, optax.sgd(lr))
    batch = steps.Batch(x, y, {})
    forward = jax.jit(lambda p: nnx.merge(graphdef, p, other)(jnp.asarray(x), log_sigma=True))
    for step in range(4):
        xi, log_sigma = (np.asarray(a, np.float64) for a in forward(state.params["model"]))
        phi = np.asarray(_geodesic_error(jnp.asarray(xi, jnp.float32), y), np.float64)
        if step < 2:
            want = np.mean(np.einsum("bsi,ij,bsj->bs", phi, sigma_inv, phi).sum(-1))
        else:
            want = np.mean(np.sum(0.5 * (phi / np.exp(log_sigma)) ** 2 + log_sigma, -1).sum(-1))
        head = np.asarray(state.params["model"]["log_sigma"]["bias"][...])
        state, loss, _ = fns.train_step(state, batch)
        np.testing.assert_allclose(float(loss), want, rtol=1e-5)
        moved = np.abs(np.asarray(state.params["model"]["log_sigma"]["bias"][...]) - head).max()
        assert (moved > 0) == (step >= 2), step
    with pytest.raises(ConfigError, match="loss="):
        steps.make_steps(graphdef, sigma_inv, optax.sgd(lr), loss="mse")
