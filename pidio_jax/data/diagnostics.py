"""Diagnostics of sequences: the dynamic acceleration and summary statistics of a domain, and
what the sampling of a synthetic IMU alone leaves in a PI feature (``experiments.describe_data``
prints them).

"Dynamic acceleration" (used by the statistics, the tests and ``experiments/describe_data``) is
the norm of the world-frame acceleration of the body excluding gravity, ``|| dv/dt ||`` (m/s^2),
estimated from the ground-truth velocity at the IMU rate by central differences (or from the
position by second differences when a sequence has no velocity); see
:func:`dynamic_acceleration`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from pidio_jax import lie
from pidio_jax.data.types import ImuSequence


def gyro_sampling_error(seq: ImuSequence, chunk: int = 10) -> float:
    """rms (rad) over the sequence's ``chunk``-sample intervals of the rotation between the
    noise-free gyro samples (``meta["gyro_clean"]``), integrated at constant rate per sample,
    and the truth ``R_i^T R_j``: the error the sampling alone leaves in a PI feature's rotation
    (1.6-1.9 mrad per 0.1 s on the medium handheld test sequences' point samples, 0.002 mrad
    averaged; ``experiments.describe_data`` prints it). Float64."""
    import jax

    from pidio_jax import preintegration

    n = (len(seq.t) - 1) // chunk * chunk
    with jax.enable_x64(True):
        feats = np.asarray(preintegration.pi_features(
            seq.meta["gyro_clean"][None, :n], np.zeros((1, n, 3)), np.diff(seq.t)[None, :n],
            chunk=chunk))[0]
        rel = np.einsum("kji,kjl->kil", seq.rot[0:n:chunk], seq.rot[chunk : n + 1 : chunk])
        r = np.asarray(lie.so3_log(np.swapaxes(np.asarray(lie.so3_exp(feats[:, :3])), -1, -2)
                                   @ rel))
    return float(np.sqrt(np.mean(np.sum(r**2, axis=-1))))


def velocity_sampling_error(seq: ImuSequence, chunk: int = 10, method: str = "accurate"
                            ) -> float:
    """rms (m/s) over the sequence's ``chunk``-sample intervals of the velocity change that the
    noise-free samples (``meta["gyro_clean"]``, ``meta["acc_clean"]``) preintegrate to by
    ``method``, against the truth's (:func:`pidio_jax.data.windows.preintegration_targets`):
    what the sampling and the method's discretisation alone leave in a PI feature's dv, i.e.
    the floor of an accelerometer calibration fit to those targets
    (``experiments.describe_data`` prints it for both methods). Float64."""
    import jax

    from pidio_jax import preintegration
    from pidio_jax.data import windows

    n = (len(seq.t) - 1) // chunk * chunk
    u = np.arange(0, n, chunk)
    vel = windows.sequence_velocity(seq)
    with jax.enable_x64(True):
        feats = np.asarray(preintegration.pi_features(
            seq.meta["gyro_clean"][None, :n], seq.meta["acc_clean"][None, :n],
            np.diff(seq.t)[None, :n], chunk=chunk, method=method))[0]
    target = windows.preintegration_targets(seq.rot[u], seq.pos[u], vel[u], seq.pos[u + chunk],
                                            vel[u + chunk], seq.t[u + chunk] - seq.t[u])
    return float(np.sqrt(np.mean(np.sum((feats[:, 3:6] - target[:, :3]) ** 2, axis=-1))))


def dynamic_acceleration(seq: ImuSequence) -> np.ndarray:
    """Dynamic acceleration (N,) in m/s^2: norm of the world-frame body acceleration excluding
    gravity, ``|| dv/dt ||``.

    Computed from the ground-truth velocity by central differences at the IMU rate (one-sided at
    the ends), or from the position by second differences when ``seq.vel`` is None.
    """
    t = seq.t
    if seq.vel is not None:
        a = np.gradient(seq.vel, t, axis=0)
    else:
        a = np.gradient(np.gradient(seq.pos, t, axis=0), t, axis=0)
    return np.linalg.norm(a, axis=-1)


def domain_statistics(seqs: Sequence[ImuSequence]) -> dict:
    """Summary statistics of a list of sequences.

    Returns a dict with ``num_sequences``, ``duration_s`` (total), and for ``dyn_acc`` (m/s^2,
    see :func:`dynamic_acceleration`), ``gyro_norm`` (rad/s, measured), ``yaw_rate`` (rad/s,
    world-z component of the true rate, from the ground-truth rotations), ``speed`` (m/s, when
    velocity is known) the percentiles p10, p50, p90, p99 and the max.
    """

    def pct(x):
        q = np.percentile(x, [10, 50, 90, 99])
        return {"p10": q[0], "p50": q[1], "p90": q[2], "p99": q[3], "max": float(np.max(x))}

    dyn = np.concatenate([dynamic_acceleration(s) for s in seqs])
    gyr = np.concatenate([np.linalg.norm(s.gyro, axis=-1) for s in seqs])
    yaw = []
    for s in seqs:
        rel = np.swapaxes(s.rot[:-1], -1, -2) @ s.rot[1:]
        w_body = lie.so3_log_f64(rel) / np.diff(s.t)[:, None]
        yaw.append(np.abs(np.einsum("nj,nj->n", s.rot[:-1, 2], w_body)))
    out = {
        "num_sequences": len(seqs),
        "duration_s": float(sum(s.duration for s in seqs)),
        "dyn_acc": pct(dyn),
        "gyro_norm": pct(gyr),
        "yaw_rate": pct(np.concatenate(yaw)),
    }
    if all(s.vel is not None for s in seqs):
        out["speed"] = pct(np.concatenate([np.linalg.norm(s.vel, axis=-1) for s in seqs]))
    return out

