"""Data parallelism: the same tiny run on 1 device (this process) and on 4 CPU devices (a
subprocess with ``--xla_force_host_platform_device_count=4``) gives the same loss curve to
float32 rounding and the same evaluation metrics."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np

from pidio_jax import evaluation, training
from tests.test_training import tiny_config

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

SCRIPT = textwrap.dedent("""
    import sys, jax
    from pidio_jax import evaluation, training
    from tests.test_parallel import handheld_config
    assert jax.device_count() == 4, jax.devices()
    training.train_and_evaluate(handheld_config(sys.argv[2]), sys.argv[1])
    evaluation.evaluate(sys.argv[1])
""")


def handheld_config(cache_dir):
    """The tiny config of test_training on the small handheld domain (finite metrics)."""
    from experiments.configs import synthetic_handheld

    cfg = synthetic_handheld.get_config("accurate,quick")
    ref = tiny_config(cache_dir=cache_dir)
    for k in ("model", "batch_size", "max_train_windows", "max_val_windows", "num_epochs",
              "log_every_steps"):
        cfg[k] = ref[k]
    cfg.data.size, cfg.data.cache_dir = "small", cache_dir
    return cfg


def _curve(workdir):
    with open(os.path.join(workdir, "metrics.jsonl")) as f:
        records = [json.loads(line) for line in f]
    return records, np.array([r["loss"] for r in records if r["split"] == "train"])


def test_one_and_four_devices_agree(tmp_path, data_cache):
    cache = data_cache
    one, four = str(tmp_path / "one"), str(tmp_path / "four")
    training.train_and_evaluate(handheld_config(cache), one)
    res_one = evaluation.evaluate(one)
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=4",
           "JAX_PLATFORMS": "cpu"}
    proc = subprocess.run([sys.executable, "-c", SCRIPT, four, cache], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    rec_one, loss_one = _curve(one)
    rec_four, loss_four = _curve(four)
    assert {r["num_devices"] for r in rec_one} == {1}
    assert {r["num_devices"] for r in rec_four} == {4}
    assert {r["num_processes"] for r in rec_four} == {1}
    assert len(loss_one) == len(loss_four) > 0
    # the batch mean is reduced in another order over 4 shards: float32 rounding only
    np.testing.assert_allclose(loss_four, loss_one, rtol=1e-4)
    res_four = json.load(open(os.path.join(four, "results.json")))
    for name, values in res_one["sequences"].items():
        for k, v in values.items():
            assert np.isfinite(v), (name, k)
            np.testing.assert_allclose(res_four["sequences"][name][k], v, rtol=1e-3)
