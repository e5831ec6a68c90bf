"""The preintegration layer in your own model: PIFeatures + a small 1-D CNN, trained with Optax.

:class:`pidio_jax.layers.PIFeatures` turns raw IMU windows into the paper's PI features inside
any Flax NNX model, and its learnable IMU calibration (gyro/acc biases, 3x3 scale-misalignment
matrices) trains end to end with the rest. The rest is not IO-Net here but a two-layer 1-D CNN
over the 20 feature steps of a 2 s window (features standardised by fixed training statistics)
that predicts the window's 20 relative-pose steps ``label_log`` (B, 20, 6) ``[rho (m),
phi (rad)]``, standardised per component; the loss is their mean squared error.
:func:`pidio_jax.layers.calibration_optimizer` gives the calibration its own Adam
(``calib_lr`` 1e-4) next to the model's ``optax.adam(lr)`` (1e-3).

The core, between the ``core`` markers below (the model class, the loss, the optimizer, the
train step and the loop), is 29 lines, blank lines included (22 without). Imports, data
loading, evaluation and printing are outside it. On the smallest synthetic handheld domain it
runs in about 20 s on 2 CPU cores (most of it data generation and compilation)::

    python -m experiments.pi_layer_example --steps=300 --method=accurate --domain=handheld

prints the loss at the start and end and each calibration parameter's largest distance from
the identity calibration (Adam moves an entry by about ``calib_lr`` per step at most).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import optax
from flax import nnx

from pidio_jax.layers import CALIB_LR, CALIBRATION_PARAMS, PIFeatures, calibration_optimizer

# ---------------------------------------------------------------- data (not part of the core)


def load_windows(domain: str = "handheld", *, method: str = "accurate", size: str = "small",
                 stride: int = 10, max_windows: int | None = None, seed: int = 0,
                 cache_dir: str | None = None) -> dict[str, np.ndarray]:
    """Training windows of a synthetic domain, standardised labels and feature statistics.

    Args:
      domain: "handheld" or "driving".
      method: preintegration method of the feature statistics ("accurate" or "forster").
      size: synthetic size ("small" is the smallest preset).
      stride: samples between window starts.
      max_windows: keep this many windows, drawn at random (None: all).
      seed: generation and subsampling seed.
      cache_dir: cache of the generated sequences and windows (None: the data config's default,
        ``$PIDIO_CACHE`` or ``~/.cache/pidio_jax``; "": no cache).

    Returns:
      {"raw": (W, 200, 6) float32 [gyro rad/s, acc m/s^2], "dt": (W, 200) float32 s,
      "target": (W, 20, 6) float32 label_log standardised per component,
      "label_mean", "label_std": (6,) [m, rad] (label = target * std + mean),
      "feat_mean", "feat_std": (9,) float32 statistics of the uncalibrated PI features
      [rad, m/s, m]}.
    """
    from pidio_jax.data import get_data_config, load_splits, make_windows

    cfg = get_data_config(f"synthetic_{domain}")
    cfg.size, cfg.seed = size, seed
    if cache_dir is not None:
        cfg.cache_dir = cache_dir
    w = make_windows(load_splits(cfg)["train"], window=cfg.window, chunk=cfg.chunk, stride=stride,
                     cache_dir=cfg.cache_dir or None)
    keep = np.arange(len(w))
    if max_windows is not None and max_windows < len(w):
        keep = np.sort(np.random.default_rng(seed).choice(len(w), max_windows, replace=False))
    # the windows' arrays, gathered from the streams (small data: materialised here)
    labels, feats = w.per_window("label_log", keep), w.inputs(method, index=keep)
    mean, std = labels.mean((0, 1)), labels.std((0, 1)) + 1e-6
    return {"raw": w.window_raw(keep), "dt": w.window_dt(keep),
            "target": ((labels - mean) / std).astype(np.float32),
            "label_mean": mean, "label_std": std, "feat_mean": feats.mean((0, 1)),
            "feat_std": (feats.std((0, 1)) + 1e-6).astype(np.float32)}


# ---------------------------------------------------------------- core: begin
class PIConvNet(nnx.Module):
    """(B, 200, 6) raw IMU [rad/s, m/s^2], (B, 200) dt [s] -> (B, 20, 6) standardised steps."""
    def __init__(self, feat_mean, feat_std, *, method="accurate", hidden=64, rngs: nnx.Rngs):
        self.pi = PIFeatures(chunk=10, method=method, calibrate=True)  # learnable calibration
        self.stats = nnx.Variable(jnp.stack([feat_mean, feat_std]))  # (2, 9), not an nnx.Param
        self.conv1 = nnx.Conv(9, hidden, kernel_size=(3,), rngs=rngs)
        self.conv2 = nnx.Conv(hidden, 6, kernel_size=(3,), rngs=rngs)

    def __call__(self, raw, dt):
        x = (self.pi(raw[..., :3], raw[..., 3:], dt) - self.stats[0]) / self.stats[1]
        return self.conv2(nnx.gelu(self.conv1(x)))  # x: (B, 20, 9) standardised PI features


def loss_fn(model, raw, dt, target):
    return jnp.mean((model(raw, dt) - target) ** 2)


@nnx.jit
def train_step(model, opt, raw, dt, target):
    loss, grads = nnx.value_and_grad(loss_fn)(model, raw, dt, target)
    opt.update(model, grads)
    return loss


def train(model, raw, dt, target, *, steps, batch_size=32, lr=1e-3, calib_lr=CALIB_LR, seed=0):
    tx = calibration_optimizer(optax.adam(lr), lr=calib_lr)  # calibration: its own Adam
    opt = nnx.Optimizer(model, tx, wrt=nnx.Param)
    for i in np.random.default_rng(seed).integers(len(raw), size=(steps, batch_size)):
        train_step(model, opt, raw[i], dt[i], target[i])  # i: (batch_size,) window indices
# ---------------------------------------------------------------- core: end

evaluate = nnx.jit(loss_fn)  # (model, raw, dt, target) -> scalar MSE, compiled once per shape


def calibration(model: PIConvNet) -> dict[str, np.ndarray]:
    """The layer's calibration as float64 arrays: gyro_bias (3,) rad/s, acc_bias (3,) m/s^2,
    gyro_matrix and acc_matrix (3, 3) (unitless)."""
    return {name: np.asarray(getattr(model.pi, name)[...], np.float64)
            for name in CALIBRATION_PARAMS}


def distance_from_identity(calib: dict[str, np.ndarray]) -> dict[str, float]:
    """Largest |entry - identity| of each calibration parameter (I for the matrices, 0 for the
    biases), in the parameter's unit."""
    return {k: float(np.abs(v - (np.eye(3) if v.ndim == 2 else 0.0)).max())
            for k, v in calib.items()}


def run(steps: int = 300, *, method: str = "accurate", domain: str = "handheld",
        seed: int = 0, batch_size: int = 32, lr: float = 1e-3, calib_lr: float = CALIB_LR,
        stride: int = 10, max_windows: int | None = None, eval_windows: int = 256,
        cache_dir: str | None = None, verbose: bool = False) -> dict:
    """Train :class:`PIConvNet` on a synthetic domain (size "small").

    Args:
      steps: Adam steps. method: "accurate" or "forster". domain: "handheld" or "driving".
      seed: data, initialisation and batch seed. batch_size: windows per step.
      lr: the model's Adam learning rate. calib_lr: the calibration's Adam learning rate.
      stride, max_windows, cache_dir: see :func:`load_windows`.
      eval_windows: the first/last loss are measured on the first this many windows.
      verbose: print the losses and the calibration's distance from identity.

    Returns:
      {"first_loss", "last_loss": float MSE of the standardised steps before/after training,
      "calibration": :func:`calibration`, "distance": :func:`distance_from_identity`,
      "steps", "lr", "calib_lr", "windows" (number of training windows)}.
    """
    d = load_windows(domain, method=method, stride=stride, max_windows=max_windows, seed=seed,
                     cache_dir=cache_dir)
    raw, dt, target = d["raw"], d["dt"], d["target"]
    ev = slice(0, min(eval_windows, len(raw)))
    model = PIConvNet(d["feat_mean"], d["feat_std"], method=method, rngs=nnx.Rngs(seed))
    first = float(evaluate(model, raw[ev], dt[ev], target[ev]))
    if verbose:
        print(f"{domain}, {len(raw)} windows, method={method}: loss at start {first:.4f}")
    train(model, raw, dt, target, steps=steps, batch_size=batch_size, lr=lr, calib_lr=calib_lr,
          seed=seed)
    last = float(evaluate(model, raw[ev], dt[ev], target[ev]))
    calib = calibration(model)
    dist = distance_from_identity(calib)
    if verbose:
        print(f"loss after {steps} steps {last:.4f}")
        print("calibration, max |entry - identity|: "
              + ", ".join(f"{k} {v:.2e}" for k, v in dist.items())
              + f" (Adam moves at most about steps * calib_lr = {steps * calib_lr:.2e})")
    return {"first_loss": first, "last_loss": last, "calibration": calib, "distance": dist,
            "steps": steps, "lr": lr, "calib_lr": calib_lr, "windows": len(raw)}


def main(argv):
    from absl import flags

    del argv
    f = flags.FLAGS
    run(f.steps, method=f.method, domain=f.domain, seed=f.seed, batch_size=f.batch_size,
        lr=f.lr, calib_lr=f.calib_lr, verbose=True)


if __name__ == "__main__":
    from absl import app, flags

    # Flags only here: the tests import several experiment modules into one process.
    flags.DEFINE_integer("steps", 300, "Adam steps.")
    flags.DEFINE_enum("method", "accurate", ["accurate", "forster"], "Preintegration method.")
    flags.DEFINE_enum("domain", "handheld", ["handheld", "driving"], "Synthetic domain (small).")
    flags.DEFINE_integer("seed", 0, "Data, initialisation and batch seed.")
    flags.DEFINE_integer("batch_size", 32, "Windows per step.")
    flags.DEFINE_float("lr", 1e-3, "The model's Adam learning rate.")
    flags.DEFINE_float("calib_lr", CALIB_LR, "The calibration's Adam learning rate.")
    app.run(main)
