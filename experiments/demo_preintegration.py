"""Prints the PI features of a sample motion with both preintegration methods.

    python -m experiments.demo_preintegration
"""

import numpy as np
from absl import app, flags

import pidio_jax

FLAGS = flags.FLAGS
flags.DEFINE_float("rate", 100.0, "IMU rate (Hz).")
flags.DEFINE_float("duration", 1.0, "Seconds of motion (a multiple of 0.1 s).")


def main(argv):
    del argv
    n = int(round(FLAGS.duration * FLAGS.rate))
    t = np.arange(n) / FLAGS.rate
    # A car-like turn: yaw rate 0.5 rad/s with a 2 Hz wobble, braking at 3 m/s^2.
    gyro = np.stack([0.05 * np.sin(4 * np.pi * t), 0.02 * np.cos(4 * np.pi * t),
                     0.5 + 0.1 * np.sin(2 * np.pi * t)], -1).astype(np.float32)
    acc = np.stack([-3.0 + 0.2 * np.sin(6 * np.pi * t), 0.5 * np.ones_like(t),
                    9.80665 + 0.1 * np.cos(6 * np.pi * t)], -1).astype(np.float32)
    dt = np.float32(1.0 / FLAGS.rate)
    np.set_printoptions(precision=5, suppress=True, linewidth=120)
    for method in pidio_jax.METHODS:
        feats = np.asarray(pidio_jax.pi_features(gyro, acc, dt, chunk=10, method=method))
        print(f"PI features ({method}), one row per 10 samples: [Log dR (rad), dv (m/s), dp (m)]")
        print(feats)
    acc_f = np.asarray(pidio_jax.pi_features(gyro, acc, dt, method="accurate"))
    fst_f = np.asarray(pidio_jax.pi_features(gyro, acc, dt, method="forster"))
    print("max |accurate - forster| per column:", np.abs(acc_f - fst_f).max(0))


if __name__ == "__main__":
    app.run(main)
