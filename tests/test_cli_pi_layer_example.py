"""experiments/pi_layer_example.py: PIFeatures inside a user's own NNX model, trained with Optax.

One short training run (40 Adam steps on the small synthetic handheld domain) checks that the
loss falls, that every calibration parameter moved, and that it moved no further than its own
learning rate allows; a subprocess runs the script's command line. Sequences and windows are
cached in a temporary folder shared by both (never in ~/.cache/pidio_jax).
"""

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from experiments import pi_layer_example as ex

ROOT = Path(__file__).resolve().parents[1]
STEPS = 40
CALIB_LR = 1e-4  # the example's default; the model's Adam rate is 1e-3


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    return str(tmp_path_factory.mktemp("pidio_cache"))


@pytest.fixture(scope="module")
def result(cache_dir):
    return ex.run(STEPS, calib_lr=CALIB_LR, cache_dir=cache_dir)


@pytest.mark.slow  # trains the example
def test_loss_falls(result):
    first, last = result["first_loss"], result["last_loss"]
    assert np.isfinite(first) and np.isfinite(last)
    # measured: 1.056 -> 0.493 (ratio 0.47) after 40 steps, seed 0
    assert last < 0.7 * first, (first, last)


@pytest.mark.slow  # trains the example
def test_calibration_moves_at_its_own_rate(result):
    calib, dist = result["calibration"], result["distance"]
    assert set(calib) == {"gyro_bias", "acc_bias", "gyro_matrix", "acc_matrix"}
    assert all(np.all(np.isfinite(v)) for v in calib.values())
    bound = STEPS * CALIB_LR  # Adam moves an entry by about its learning rate per step at most
    for name, d in dist.items():
        # the gradients reached every parameter: each moved (measured 0.65-0.77 of the bound)
        assert d > 0.25 * bound, (name, d, bound)
        # ...at the calibration's rate: with the model's 1e-3 it moves ~6-8x the bound
        assert d <= bound * (1 + 1e-3), (name, d, bound)


def test_core_is_under_30_lines():
    src = Path(ex.__file__).read_text().splitlines()
    begin = next(i for i, s in enumerate(src) if "core: begin" in s)
    end = next(i for i, s in enumerate(src) if "core: end" in s)
    assert end - begin - 1 < 30


@pytest.mark.slow  # trains the example
def test_script_runs(cache_dir):
    # XLA's optimisation stays off as the suite sets it (tests/conftest.py): 3 steps are all
    # compilation
    env = dict(os.environ, PIDIO_CACHE=cache_dir, JAX_PLATFORMS="cpu")
    proc = subprocess.run(
        [sys.executable, "-m", "experiments.pi_layer_example", "--steps=3"],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    start = re.search(r"loss at start (\S+)", proc.stdout)
    end = re.search(r"loss after 3 steps (\S+)", proc.stdout)
    assert start and end, proc.stdout
    assert np.isfinite(float(start.group(1))) and np.isfinite(float(end.group(1)))
    assert "calibration, max |entry - identity|" in proc.stdout
