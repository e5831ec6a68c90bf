"""experiments.export: a predictor serialised with jax.export, called in a fresh process that
imports only jax and numpy, gives the predictor's increments to 1e-5 for any batch size."""

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from helpers import KINDS, WINDOW, tiny_predictor

from experiments.export import export_predictor

CALLER = textwrap.dedent("""
    import sys
    import jax
    import numpy as np
    for path in sys.argv[1:]:
        exported = jax.export.deserialize(open(path, "rb").read())
        z = np.load(path + ".in.npz")
        xi = exported.call(z["gyro"], z["acc"], z["dt"])
        np.save(path + ".out.npy", np.asarray(xi))
    banned = [m for m in ("pidio_jax", "flax", "optax", "orbax", "experiments")
              if any(k == m or k.startswith(m + ".") for k in sys.modules)]
    assert not banned, banned
    print("ok")
""")


@pytest.mark.slow  # three exports and a subprocess that compiles them
def test_exported_increments_match_in_a_jax_only_process(tmp_path):
    rng = np.random.default_rng(0)
    paths, expected = [], {}
    for name, (mode, pi_layer) in sorted(KINDS.items()):
        p = tiny_predictor(mode, pi_layer, seed=3)
        path = str(tmp_path / f"{name}.jaxexport")
        with open(path, "wb") as f:
            f.write(export_predictor(p).serialize())
        b = {"raw": 1, "accurate": 3, "e2e": 5}[name]  # one file serves any batch
        gyro = rng.normal(0, 0.3, (b, WINDOW, 3)).astype(np.float32)
        acc = (rng.normal(0, 1, (b, WINDOW, 3)) + [0, 0, 9.81]).astype(np.float32)
        dt = rng.uniform(0.0099, 0.0101, (b, WINDOW)).astype(np.float32)
        np.savez(path + ".in.npz", gyro=gyro, acc=acc, dt=dt)
        expected[path] = p.increments(gyro, acc, dt)
        paths.append(path)
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env.pop("PYTHONPATH", None)
    res = subprocess.run([sys.executable, "-c", CALLER, *paths], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    assert res.stdout.strip().endswith("ok")
    for path, want in expected.items():
        got = np.load(path + ".out.npy")
        assert got.shape == want.shape and got.dtype == np.float32
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-5, err_msg=path)
        assert np.abs(want).max() > 1e-3  # not a trivially small output


def test_a_model_with_the_head_exports_its_log_sigma():
    """The exported function of a model with the covariance head returns (ξ, log σ), equal
    to the model's own outputs on the same windows."""
    import jax
    import jax.numpy as jnp
    from flax import nnx

    from pidio_jax import models
    from pidio_jax.predictor import Predictor
    from pidio_jax.preintegration import pi_features

    model = models.IONet("accurate", window=WINDOW, chunk=4, hidden=8, fc_features=(8,),
                         uncertainty="diagonal", rngs=nnx.Rngs(params=1))
    rng = np.random.default_rng(1)
    k = model.log_sigma.kernel
    k[...] = jnp.asarray(rng.normal(0, 0.3, k.shape), jnp.float32)
    p = Predictor(model=model, info={}, rate_hz=100.0)
    exported = jax.export.deserialize(export_predictor(p).serialize())
    gyro = rng.normal(0, 0.3, (2, WINDOW, 3)).astype(np.float32)
    acc = (rng.normal(0, 1, (2, WINDOW, 3)) + [0, 0, 9.81]).astype(np.float32)
    dt = np.full((2, WINDOW), 0.01, np.float32)
    xi, log_sigma = exported.call(gyro, acc, dt)
    want_xi, want_ls = model(pi_features(gyro, acc, dt, chunk=4, method="accurate"),
                             log_sigma=True)
    np.testing.assert_allclose(np.asarray(xi), np.asarray(want_xi), rtol=0, atol=1e-5)
    np.testing.assert_allclose(np.asarray(log_sigma), np.asarray(want_ls), rtol=0, atol=1e-5)
    assert np.ptp(np.asarray(log_sigma)) > 1e-2  # the head's output, not a constant
