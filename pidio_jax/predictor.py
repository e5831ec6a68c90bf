"""A trained model as a predictor: window increments, whole-recording trajectories, streaming::

    predictor = load_predictor("runs/quick")  # pidio_jax.predictor; the best checkpoint
    times, poses = predictor.trajectory(t, gyro, acc)           # (K,), (K, 4, 4)
    stream = predictor.stream()
    for t_blk, g_blk, a_blk in blocks:                          # any block sizes
        new_times, new_poses = stream.push(t_blk, g_blk, a_blk)
    filtered = predictor.stream(filter=True)                    # the EKF as samples arrive
    result = filtered.push(t_blk, g_blk, a_blk)                 # a FilterResult

A recording of M samples at the model's rate (t s (M,), gyro rad/s (M, 3), acc m/s^2 (M, 3))
is cut as :func:`pidio_jax.evaluation.evaluate` cuts a test sequence: consecutive,
non-overlapping windows of N samples (``predictor.window``, 2 s) starting at samples 0, N, 2N,
..., each needing the sample after it (its end time), so a recording holds ``(M - 1) // N``
windows when it is longer than N samples; samples after the last whole window are not used.
Each window gives K = N / chunk se(3) steps of 0.1 s (``predictor.increments``), chained in time
order into a trajectory of ``W * K + 1`` poses at the times of the steps' first samples (the
last at the end of the last window), chained as ``evaluate`` chains them
(:func:`pidio_jax.evaluation.chain_windows`), starting at ``initial_pose`` (default identity);
the poses equal ``evaluate``'s to float32 rounding (it runs other batch shapes).

The model's inputs are made inside one jitted function: sample intervals ``dt[k] = t[k+1] -
t[k]`` (s), then the raw samples (IO-Net), the PI features of each chunk (PI-Net, computed as
:func:`pidio_jax.pi_features`), or the raw samples and intervals through the learned
calibration (end-to-end PI-Net); the input and output normalisation live in the model.

Inputs unlike the training data. The input normalisation in the checkpoint is the training
windows' per-channel mean and spread of the model's inputs (the raw samples for IO-Net, the PI
features of the identity calibration for PI-Net and the end-to-end PI-Net). Standardised by it,
the training inputs have mean 0 and spread 1 in every channel; :meth:`Predictor.input_mismatch`
standardises a recording's inputs the same way and names the channels whose mean is more than
:data:`INPUT_MEAN_LIMIT` (4) training spreads from the training mean, or whose spread is more
than :data:`INPUT_SPREAD_LIMIT` (4) times or less than a quarter of the training spread.
Whatever the training distribution, at most 1/16 of its samples lie 4 or more spreads from its
mean (Chebyshev), so a recording whose average lies there is not what the model learned from. On
the small synthetic domains (IO-Net and PI-Net inputs of 40-sample windows), the driving test
recordings against the driving training data stay within 1.5 spreads (mean) and 0.38-1.09
times (spread) in every channel; each handheld test recording has a channel 5.8-31 spreads off
and one spreading 29-53 times as much. The rate is not part of this check: a rate off the
model's is an error (:func:`check_rate`) until the recording is resampled to the model's rate
(:meth:`Predictor.to_model_rate`, :mod:`pidio_jax.resample`; ``experiments.predict`` does it).
:meth:`Predictor.trajectory` warns (:class:`InputMismatchWarning`) when a recording fails it.

Imports of the workdir code are in :func:`_load_model` and :func:`model_workdirs_inside`
only.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import types
import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pidio_jax import checkpoint as ckpt
from pidio_jax import evaluation, lie, metrics, pretrained, schema
from pidio_jax.data import parsing
from pidio_jax.errors import UserError

#: Default windows per jitted call (:attr:`Predictor.batch`).
BATCH = 8
#: Relative tolerance on the recording's sample interval against the model's rate.
RATE_TOLERANCE = parsing.RATE_TOLERANCE
#: :meth:`Predictor.input_mismatch`: the largest distance of a recording's channel mean from
#: the training mean, in training spreads (standard deviations).
INPUT_MEAN_LIMIT = 4.0
#: :meth:`Predictor.input_mismatch`: the largest factor between a recording's channel spread
#: and the training spread, either way.
INPUT_SPREAD_LIMIT = 4.0


class RecordingError(UserError, ValueError):
    """A recording cannot be used by a predictor (shapes, finiteness, clock, rate)."""


class InputMismatchWarning(UserWarning):
    """A recording's model inputs are far from the training data's
    (:meth:`Predictor.input_mismatch`)."""


def input_channels(mode: str) -> tuple[str, ...]:
    """Names (with units) of the model input channels of ``mode``, in the normalisation's
    order: gyro and acc for ``"raw"``, the PI features [Log(dR), dv, dp] otherwise."""
    axes = ("x", "y", "z")
    if mode == "raw":
        return (*(f"gyro {a} (rad/s)" for a in axes), *(f"acc {a} (m/s^2)" for a in axes))
    return (*(f"PI Log(dR) {a} (rad)" for a in axes), *(f"PI dv {a} (m/s)" for a in axes),
            *(f"PI dp {a} (m)" for a in axes))


def model_workdirs_inside(folder: str) -> list[str]:
    """Sorted names of the sub-folders of ``folder`` that hold a ``config.json`` (the model
    workdirs of an ``experiments.reproduce`` output folder)."""
    from pidio_jax import workdir as wd

    try:
        names = os.listdir(folder)
    except OSError:
        return []
    return sorted(n for n in names if os.path.isfile(os.path.join(folder, n, wd.CONFIG_FILE)))


def _load_model(workdir: str, which: str | int):
    """``(model, info)`` of a workdir's checkpoint, and its config (the workdir interface).

    A folder without a config that holds model workdirs (an ``experiments.reproduce`` output
    folder) is a WorkdirError naming them."""
    from pidio_jax import workdir as wd
    from pidio_jax.errors import WorkdirError

    if os.path.isdir(workdir) and not os.path.lexists(os.path.join(workdir, wd.CONFIG_FILE)):
        inside = model_workdirs_inside(workdir)
        if inside:
            raise WorkdirError(
                f"{workdir} is not a model workdir but holds {len(inside)} of them: "
                f"{', '.join(inside)}; give one of them, e.g. {os.path.join(workdir, inside[0])}")
    model, info = ckpt.load_model(workdir, which=which)
    return model, info, info["config"]


def _model_rate(config) -> float:

    return float(schema.check_rate(config.data))


def make_increments_fn(model, *, log_sigma: bool = False):
    """Pure ``f(params, gyro (B, N, 3), acc (B, N, 3), dt (B, N)) -> xi (B, N // chunk, 6)``
    float32 of ``model`` (deterministic) and its ``params`` (the model state); with
    ``log_sigma`` (a model with the covariance head) ``f`` returns the pair (ξ, log σ), log σ
    (B, N // chunk, 6) [log m, log rad per step]."""
    from flax import nnx

    graphdef, state = nnx.split(model)
    mode, chunk, pi_layer = model.mode, model.chunk, model.pi_layer

    def f(params, gyro, acc, dt):
        gyro = jnp.asarray(gyro, jnp.float32)
        acc = jnp.asarray(acc, jnp.float32)
        dt = jnp.asarray(dt, jnp.float32)
        m = nnx.merge(graphdef, params)
        if pi_layer:
            x = jnp.concatenate([gyro, acc, dt[..., None]], -1)
        elif mode == "raw":
            x = jnp.concatenate([gyro, acc], -1)
        else:
            from pidio_jax.preintegration import pi_features

            x = pi_features(gyro, acc, dt, chunk=chunk, method=mode)
        return m(x, deterministic=True, log_sigma=log_sigma)

    return f, state


@dataclasses.dataclass
class Predictor:
    """A trained model applied to IMU windows and recordings (see the module docstring).

    Attributes:
      model: the restored :class:`pidio_jax.models.IONet`.
      info: the checkpoint's ``{"step", "epoch", "sigma", "config"}``.
      rate_hz: the model's IMU rate (Hz).
      batch: windows per call of the network (fewer are zero-padded). A stream and a
        trajectory run this same compiled batch, so they agree bit for bit (XLA's float
        rounding may depend on the batch shape); smaller is a lower streaming latency (a
        window-completing push computes one batch), larger a higher throughput.
      workdir: the model's workdir (where :meth:`filter` reads a model's fixed Σ), or None.
    """

    model: object
    info: dict
    rate_hz: float
    batch: int = BATCH
    workdir: str | None = None

    def __post_init__(self):
        f, self._params = make_increments_fn(self.model)
        self._fn = f
        self._xi = jax.jit(f)
        self._xi_rel = jax.jit(lambda p, g, a, d: (lambda xi: (xi, lie.se3_exp(xi)))(f(p, g, a, d)))

    @property
    def window(self) -> int:
        """Samples per window, N."""
        return int(self.model.window)

    @property
    def chunk(self) -> int:
        """Samples per se(3) step."""
        return int(self.model.chunk)

    @property
    def steps(self) -> int:
        """se(3) steps per window, K = N / chunk."""
        return self.window // self.chunk

    def increments(self, gyro, acc, dt) -> np.ndarray:
        """se(3) steps of windows.

        Args:
          gyro: (B, N, 3) rad/s; acc: (B, N, 3) m/s^2; dt: (B, N) s, ``dt[:, k]`` the interval
            from sample k to the next (float32 is what the model computes in).

        Returns:
          (B, K, 6) float32 twists ``[rho (m), phi (rad)]``, one per 0.1 s step; step k's pose
          change is ``lie.se3_exp(xi[:, k])``.
        """
        gyro, acc, dt = (np.asarray(x, np.float32) for x in (gyro, acc, dt))
        n = self.window
        if gyro.ndim != 3 or gyro.shape[1:] != (n, 3) or acc.shape != gyro.shape \
                or dt.shape != gyro.shape[:2]:
            raise RecordingError(
                f"increments expects gyro, acc (B, {n}, 3) and dt (B, {n}); got gyro "
                f"{gyro.shape}, acc {acc.shape}, dt {dt.shape}")
        return np.asarray(self._xi(self._params, gyro, acc, dt))

    def function(self, *, log_sigma: bool = False):
        """``f(gyro, acc, dt) -> xi`` with the model state bound (what export serialises);
        with ``log_sigma`` (a model with the covariance head, ``model.uncertainty ==
        "diagonal"``) ``f`` returns the pair (ξ, log σ) (:func:`make_increments_fn`)."""
        if not log_sigma:
            params, fn = self._params, self._fn
            return lambda gyro, acc, dt: fn(params, gyro, acc, dt)
        fn, params = make_increments_fn(self.model, log_sigma=True)
        return lambda gyro, acc, dt: fn(params, gyro, acc, dt)

    def _batches(self, streams: tuple, starts: np.ndarray):
        """The windows starting at ``starts`` (W,) of :meth:`_streams`, gathered :attr:`batch`
        a time, the last zero-padded to the full batch (one compiled shape): yields
        (gyro, acc, dt, pad)."""
        b = self.batch
        for s in range(0, starts.shape[0], b):
            g, a, d = self._gather(streams, starts[s : s + b])
            pad = b - g.shape[0]
            if pad:
                g, a, d = (np.concatenate([x, np.zeros((pad, *x.shape[1:]), x.dtype)])
                           for x in (g, a, d))
            yield g, a, d, pad

    def _rel(self, streams: tuple, starts: np.ndarray) -> np.ndarray:
        """(W, K, 4, 4) float64 step poses of the windows starting at ``starts`` (W,) of
        :meth:`_streams`, gathered and run :attr:`batch` windows a call (the last zero-padded):
        one compiled shape for trajectories and streams alike."""
        out, b = [], self.batch
        for g, a, d, pad in self._batches(streams, starts):
            rel = self._xi_rel(self._params, g, a, d)[1]
            out.append(np.asarray(rel, np.float64)[: b - pad])
        return np.concatenate(out, 0) if out else np.zeros((0, self.steps, 4, 4))

    def _streams(self, t, gyro, acc, first: int = 0) -> tuple[tuple, np.ndarray]:
        """((gyro (M, 3), acc (M, 3), dt (M - 1,)) float32, the starts (W,) of the windows at
        ``first``, ``first + N``, ... of arrays whose sample ``first + W * N`` exists)."""
        n = self.window
        count = max(0, (len(t) - 1 - first) // n)
        starts = first + n * np.arange(count, dtype=np.int64)
        streams = (np.asarray(gyro, np.float32), np.asarray(acc, np.float32),
                   np.diff(t).astype(np.float32))
        return streams, starts

    def _gather(self, streams: tuple, starts: np.ndarray) -> tuple:
        """float32 gyro, acc (B, N, 3) and dt (B, N) of the windows ``starts`` (B,)."""
        idx = starts[:, None] + np.arange(self.window)[None]
        return tuple(x[idx] for x in streams)

    def _windows(self, t, gyro, acc, first: int = 0):
        """float32 windows starting at ``first``, ``first + N``, ... of arrays whose sample
        ``first + W * N`` exists: gyro, acc (W, N, 3), dt (W, N) and the start indices."""
        streams, starts = self._streams(t, gyro, acc, first)
        return (*self._gather(streams, starts), starts)

    def check_recording(self, t, gyro, acc, *, rate: bool = True
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Checked float64 copies of a recording's ``t (M,), gyro (M, 3), acc (M, 3)``.

        Raises:
          RecordingError: wrong shapes, non-finite values, times not increasing, or (``rate``)
            a median sample interval more than 1 % off the model's rate (naming both rates).
        """
        t = np.asarray(t, np.float64)
        gyro = np.asarray(gyro, np.float64)
        acc = np.asarray(acc, np.float64)
        m = t.shape[0] if t.ndim == 1 else -1
        if t.ndim != 1 or gyro.shape != (m, 3) or acc.shape != (m, 3):
            raise RecordingError(f"a recording is t (M,), gyro (M, 3), acc (M, 3); got t "
                                 f"{t.shape}, gyro {gyro.shape}, acc {acc.shape}")
        for name, x in (("t", t), ("gyro", gyro), ("acc", acc)):
            bad = np.flatnonzero(~np.isfinite(x.reshape(m, -1)).all(-1))
            if bad.size:
                raise RecordingError(f"{name} is not finite at sample {int(bad[0])}")
        d = np.diff(t)
        if d.size and not (d > 0).all():
            k = int(np.flatnonzero(d <= 0)[0])
            raise RecordingError(f"timestamps do not increase at sample {k + 1} "
                                 f"({float(t[k])!r} s then {float(t[k + 1])!r} s)")
        if rate and d.size:
            check_rate(1.0 / float(np.median(d)), self.rate_hz)
        return t, gyro, acc

    def to_model_rate(self, recordings, *, resample: bool = True, name: str = "the recording"
                      ) -> list:
        """The recordings at the model's rate: each one whose median sample interval is more
        than 1 % off the model's rate resampled (:func:`pidio_jax.resample.resample_sequence`:
        the IMU averaged over each new interval, the truth interpolated), the others as they
        are; one log line says which were resampled, from and to which rate.

        Args:
          recordings: objects with ``t`` (M,) s, ``gyro``, ``acc`` (M, 3) and optionally the
            truth ``rot`` (M, 3, 3), ``pos`` (M, 3), ``vel`` (M, 3) or None at every sample
            (dataclasses: :class:`pidio_jax.data.inputs.Part`,
            :class:`pidio_jax.data.ImuSequence`), checked as :meth:`check_recording` checks
            them (the rate aside).
          resample: False: a rate off the model's is the :func:`check_rate` error instead.
          name: the recordings' name in the log line.

        Returns:
          the list of recordings, the resampled ones as copies (``dataclasses.replace``).

        Raises:
          RecordingError: as :meth:`check_recording` (the rate with ``resample=False``), or a
            recording that cannot be resampled (:class:`pidio_jax.resample.ResampleError`).
        """
        from absl import logging

        from pidio_jax import resample as rs

        out, rates = [], []
        for rec in recordings:
            self.check_recording(rec.t, rec.gyro, rec.acc, rate=not resample)
            rate = rs.median_rate(rec.t) if np.size(rec.t) > 1 else self.rate_hz
            if not rs.needs_resampling(rate, self.rate_hz):
                out.append(rec)
                continue
            try:
                t, gyro, acc = rs.resample_imu(rec.t, rec.gyro, rec.acc, self.rate_hz)
            except rs.ResampleError as e:
                raise RecordingError(f"{name}: {e}") from None
            new = dict(t=t, gyro=gyro, acc=acc)
            if getattr(rec, "rot", None) is not None:
                rot, pos, vel = rs.interpolate_truth(rec.t, rec.rot, rec.pos, t,
                                                     getattr(rec, "vel", None))
                new.update(rot=rot, pos=pos)
                if hasattr(rec, "vel"):
                    new["vel"] = vel
            out.append(dataclasses.replace(rec, **new))
            rates.append(rate)
        if rates:
            logging.info("%s: resampled %d of %d part(s) from %s to the model's %.4g Hz (the "
                         "mean over each new interval, pidio_jax.resample)", name, len(rates),
                         len(out), rs.rates_text(rates), self.rate_hz)
        return out

    def input_statistics(self, t, gyro, acc) -> tuple[int, np.ndarray, np.ndarray]:
        """Per-channel statistics of the model inputs of a recording's windows, standardised by
        the model's input normalisation (module docstring, "Inputs unlike the training data").

        Args:
          t: (M,) s; gyro: (M, 3) rad/s; acc: (M, 3) m/s^2 (checked as :meth:`trajectory`
            checks them; the rate is not checked).

        Returns:
          ``(count, sums (C,), squares (C,))`` float64 over the ``count`` input rows of the
          windows :meth:`trajectory` uses (W * N samples in IO-Net, W * K chunks otherwise):
          the sums of the standardised inputs and of their squares, so that the statistics of
          several recordings add up. Channels as :func:`input_channels`.
        """
        t, gyro, acc = self.check_recording(t, gyro, acc, rate=False)
        g, a, d, starts = self._windows(t, gyro, acc)
        x = self._inputs(g, a, d).astype(np.float64)
        mean = np.asarray(self.model.input_mean[...], np.float64)
        std = np.asarray(self.model.input_std[...], np.float64)
        u = ((x - mean) / std).reshape(-1, mean.size)
        return u.shape[0], u.sum(0), np.square(u).sum(0)

    def _inputs(self, g: np.ndarray, a: np.ndarray, d: np.ndarray) -> np.ndarray:
        """The inputs the normalisation applies to, of W windows: (W, N, 6) [gyro, acc] in
        IO-Net, else (W, K, 9) PI features of the identity calibration."""
        if self.model.mode == "raw":
            return np.concatenate([g, a], -1)
        if not hasattr(self, "_pi_fn"):
            from pidio_jax.preintegration import pi_features

            chunk, method = self.chunk, self.model.mode
            self._pi_fn = jax.jit(lambda g, a, d: pi_features(g, a, d, chunk=chunk,
                                                              method=method))
        out, b = [], self.batch
        for s in range(0, g.shape[0], b):  # one compiled shape, as :meth:`_rel`
            parts = [x[s : s + b] for x in (g, a, d)]
            pad = b - parts[0].shape[0]
            if pad:
                parts = [np.concatenate([x, np.zeros((pad, *x.shape[1:]), x.dtype)])
                         for x in parts]
            out.append(np.asarray(self._pi_fn(*parts))[: b - pad])
        return np.concatenate(out, 0) if out else np.zeros((0, self.steps, 9), np.float32)

    def input_mismatch(self, *recordings) -> str | None:
        """Why recordings are unlike the model's training data, or None when they are not.

        The standardised inputs of all the recordings' windows (:meth:`input_statistics`,
        pooled) are compared channel by channel with the training data's, which have mean 0
        and spread 1: a channel fails when its mean is more than :data:`INPUT_MEAN_LIMIT`
        from 0, or its spread (standard deviation) more than :data:`INPUT_SPREAD_LIMIT` times
        or less than 1 / :data:`INPUT_SPREAD_LIMIT` of 1 (module docstring).

        Args:
          *recordings: ``(t (M,) s, gyro (M, 3) rad/s, acc (M, 3) m/s^2)`` each, for example
            the parts of one recording.

        Returns:
          One sentence naming the failing channels (the worst three, with their mean in
          training spreads from the training mean and their spread as a multiple of the
          training spread), or None (also when there is no whole window).
        """
        count, sums, squares = 0, 0.0, 0.0
        for rec in recordings:
            n, s1, s2 = self.input_statistics(*rec)
            count, sums, squares = count + n, sums + s1, squares + s2
        if not count:
            return None
        mean = sums / count
        spread = np.sqrt(np.maximum(squares / count - mean**2, 0.0))
        excess = np.maximum(np.abs(mean) / INPUT_MEAN_LIMIT,
                            np.maximum(spread, 1.0 / np.maximum(spread, 1e-300))
                            / INPUT_SPREAD_LIMIT)
        bad = [int(c) for c in np.argsort(-excess, kind="stable") if excess[c] > 1.0]
        if not bad:
            return None
        names = input_channels(self.model.mode)
        what = "; ".join(f"{names[c]} mean {mean[c]:+.1f} training spreads from the training "
                         f"mean, spread {spread[c]:.2g} x the training spread" for c in bad[:3])
        more = (f" (and {len(bad) - 3} more channel{'s' if len(bad) > 4 else ''})"
                if len(bad) > 3 else "")
        return (f"the recording is unlike the data the model was trained on: {what}{more} "
                f"(limits: a mean within {INPUT_MEAN_LIMIT:g} training spreads, a spread within "
                f"1/{INPUT_SPREAD_LIMIT:g} to {INPUT_SPREAD_LIMIT:g} x); its predictions may be "
                "far off (for example a driving model given a handheld recording)")

    def trajectory(self, t, gyro, acc, initial_pose=None, *, check_inputs: bool = True
                   ) -> tuple[np.ndarray, np.ndarray]:
        """The model's trajectory over a whole recording (module docstring).

        Args:
          t: (M,) s, increasing, at the model's rate; gyro: (M, 3) rad/s; acc: (M, 3) m/s^2.
          initial_pose: (4, 4) world-from-body pose at ``t[0]``; default the identity.
          check_inputs: warn once (:class:`InputMismatchWarning`) when the recording's inputs
            are unlike the training data's (:meth:`input_mismatch`).

        Returns:
          ``(times (P,), poses (P, 4, 4))`` float64 with ``P = W * K + 1`` for W whole windows
          (P = 0 when the recording is not longer than one window): ``times`` on the
          recording's clock, one pose per 0.1 s step, ``poses`` world-from-body.
        """
        t, gyro, acc = self.check_recording(t, gyro, acc)
        streams, starts = self._streams(t, gyro, acc)
        if not starts.size:
            return np.zeros(0), np.zeros((0, 4, 4))
        if check_inputs:
            reason = self.input_mismatch((t, gyro, acc))
            if reason:
                warnings.warn(reason, InputMismatchWarning, stacklevel=2)
        _, poses = evaluation.chain_windows(self._rel(streams, starts))
        times = evaluation.trajectory_times(types.SimpleNamespace(t=t), starts, self.window,
                                            self.chunk)
        return times, _moved(poses, initial_pose)

    def _steps(self, streams: tuple, starts: np.ndarray, log_sigma: bool
               ) -> tuple[np.ndarray, np.ndarray | None]:
        """The se(3) steps (W * K, 6) float32 of the windows ``starts`` (as :meth:`_rel` runs
        them, :attr:`batch` windows a call) and, with ``log_sigma``, their log σ (W * K, 6)."""
        if log_sigma and not hasattr(self, "_xi_sigma"):
            f, _ = make_increments_fn(self.model, log_sigma=True)
            self._xi_sigma = jax.jit(f)
        fn = self._xi_sigma if log_sigma else self._xi
        xis, sigmas, b = [], [], self.batch
        for g, a, d, pad in self._batches(streams, starts):
            out = fn(self._params, g, a, d)
            xi, ls = out if log_sigma else (out, None)
            xis.append(np.asarray(xi)[: b - pad].reshape(-1, 6))
            if log_sigma:
                sigmas.append(np.asarray(ls)[: b - pad].reshape(-1, 6))
        return np.concatenate(xis), (np.concatenate(sigmas) if log_sigma else None)

    @property
    def filter_method(self) -> str:
        """The preintegration the filter propagates with: the model's integrator (``forster``
        or ``accurate``; ``accurate`` for IO-Net, whose inputs are the raw samples)."""
        return self.model.mode if self.model.mode in ("forster", "accurate") else "accurate"

    def step_sigma(self, log_sigma=None) -> tuple[np.ndarray, str]:
        """The covariance of the model's steps and where it comes from: ``(diag(exp(2 log
        σ)) (S, 6, 6), "head")`` for a model with the covariance head given its log σ (S, 6),
        else ``(the workdir's fixed Σ (6, 6), "fixed")`` (:func:`pidio_jax.uncertainty.
        fixed_sigma`, computed and stored on first use) float64, m² and rad²."""
        if log_sigma is not None:
            from pidio_jax import filter as flt

            return np.asarray(flt.sigma_from_log_std(np.asarray(log_sigma, np.float64)),
                              np.float64), "head"
        if self.workdir is None:
            raise UserError("the model has no covariance head and the predictor no workdir to "
                            "read its fixed Σ from: load it with load_predictor(workdir)")
        from pidio_jax import uncertainty

        return uncertainty.fixed_sigma(self.workdir, self.model, int(self.info["step"]),
                                       self.info["config"]), "fixed"

    def filter_params(self):
        """The :class:`pidio_jax.filter.FilterParams` of the model's config block ``filter``
        (the ``mems`` preset for a config without one)."""
        from pidio_jax import filter as flt

        return flt.check_filter_config(self.info["config"].get("filter"))

    def filter(self, t, gyro, acc, *, truth_rot=None, truth_pos=None, truth_vel=None,
               params=None, imu_only: bool = False, check_inputs: bool = True,
               float64: bool = True) -> FilterResult:
        """The network's steps fused with the IMU by the error-state EKF
        (:func:`pidio_jax.filter.run_filter`) over a whole recording.

        The network runs over the windows :meth:`trajectory` uses (W whole windows, S = W * K
        steps); the filter propagates the IMU samples ``0 .. W * N - 1`` with the model's
        integrator (:attr:`filter_method`) and chunk and updates with each step, its
        covariance the head's (a model with ``model.uncertainty == "diagonal"``) or the
        workdir's fixed Σ (:meth:`step_sigma`).

        Args:
          t: (M,) s, increasing, at the model's rate; gyro: (M, 3) rad/s; acc: (M, 3) m/s^2.
          truth_rot, truth_pos, truth_vel: (3, 3), (3,), (3,) the true world-from-body pose
            (and velocity, m/s) at ``t[0]``: the initial state ("truth"); without them a static
            alignment from the first samples ("static alignment": roll and pitch from gravity,
            yaw 0, at the origin).
          params: :class:`pidio_jax.filter.FilterParams` (default :meth:`filter_params`).
          imu_only: no updates: the IMU alone, propagated from the same initial state.
          check_inputs: warn when the recording is unlike the training data (as
            :meth:`trajectory`).
          float64: run the filter in float64 (inside ``jax.enable_x64``; the network stays
            float32). In float32 the covariance of a long recording can lose its positive
            definiteness when the steps' Σ is small against the state's (a tiny model's fixed
            Σ of 1.5e-7 rad² made it non-finite after 119 updates on a 13.8 s driving test
            recording); ``False`` runs it in float32.

        Returns:
          :class:`FilterResult` (S + 1 poses at the steps' first samples, the last at the end
          of the last window, as :meth:`trajectory`'s; empty when there is no whole window).
        """
        from pidio_jax import filter as flt

        t, gyro, acc = self.check_recording(t, gyro, acc)
        streams, starts = self._streams(t, gyro, acc)
        params = self.filter_params() if params is None else params
        if not starts.size:
            return FilterResult(np.zeros(0), np.zeros((0, 4, 4)), np.zeros((0, 3)),
                                np.zeros((0, 15, 15)), np.zeros((0, 3)), np.zeros((0, 3)),
                                np.zeros((0, 6)), np.zeros((0, 6, 6)), "", "")
        if check_inputs:
            reason = self.input_mismatch((t, gyro, acc))
            if reason:
                warnings.warn(reason, InputMismatchWarning, stacklevel=2)
        n = int(starts[-1]) + self.window
        head = getattr(self.model, "uncertainty", "none") == "diagonal"
        xi, log_sigma = self._steps(streams, starts, head)
        if imu_only:
            meas, sigma, source = None, None, "none"
        else:
            meas = xi
            sigma, source = self.step_sigma(log_sigma if head else None)
        dt = np.diff(t)[:n]
        f64 = lambda x: None if x is None else np.asarray(x, np.float64)  # noqa: E731
        with jax.enable_x64(bool(float64)):
            out = flt.run_filter(gyro[:n], acc[:n], dt, f64(meas), f64(sigma), params,
                                 chunk=self.chunk, method=self.filter_method,
                                 truth_rot=f64(truth_rot), truth_pos=f64(truth_pos),
                                 truth_vel=f64(truth_vel), align_samples=min(ALIGN_SAMPLES, n))
            out = out._replace(**{k: np.asarray(v, np.float64) for k, v in
                                  out._asdict().items() if k != "init"})
        poses = np.tile(np.eye(4), (out.rot.shape[0], 1, 1))
        poses[:, :3, :3] = np.asarray(out.rot, np.float64)
        poses[:, :3, 3] = np.asarray(out.pos, np.float64)
        times = t[np.arange(out.rot.shape[0]) * self.chunk]
        step_cov = np.zeros((0, 6, 6)) if sigma is None else np.broadcast_to(
            np.asarray(sigma, np.float64), (xi.shape[0], 6, 6))
        return FilterResult(times, poses, np.asarray(out.vel, np.float64),
                            np.asarray(out.cov, np.float64),
                            np.asarray(out.gyro_bias, np.float64),
                            np.asarray(out.acc_bias, np.float64), np.asarray(xi, np.float64),
                            step_cov, out.init, source)

    def stream(self, initial_pose=None, *, filter: bool = False, initial_velocity=None,
               params=None, float64: bool = True) -> Stream:
        """A :class:`Stream` that predicts while samples arrive, or with ``filter`` a
        :class:`FilterStream` that filters them as :meth:`filter` does (``initial_pose`` then
        the true pose at the first sample, else a static alignment; ``initial_velocity`` (3,)
        m/s, ``params`` and ``float64`` as :meth:`filter`'s)."""
        if filter:
            return FilterStream(self, initial_pose, initial_velocity=initial_velocity,
                                params=params, float64=float64)
        if initial_velocity is not None or params is not None:
            raise UserError("initial_velocity and params are the filter's: "
                            "stream(..., filter=True)")
        return Stream(self, initial_pose)


class FilterResult(NamedTuple):
    """:meth:`Predictor.filter`'s output, float64, P = S + 1 poses at the step boundaries.

    Attributes:
      times: (P,) s on the recording's clock.
      poses: (P, 4, 4) world-from-body.
      vel: (P, 3) m/s, world frame.
      cov: (P, 15, 15) error-state covariance (:data:`pidio_jax.filter.ERROR_STATE`: dθ rad,
        dv m/s, dp m, gyro bias rad/s, acc bias m/s^2).
      gyro_bias: (P, 3) rad/s; acc_bias: (P, 3) m/s^2.
      steps: (S, 6) the network's se(3) steps ``[rho (m), phi (rad)]``.
      step_cov: (S, 6, 6) the covariance the updates used (m², rad²; (0, 6, 6) for the IMU
        alone).
      init: how the initial state was made: "truth" or "static alignment".
      sigma_source: "head" (the model's predicted Σ), "fixed" (the workdir's fixed Σ) or
        "none" (the IMU alone).
    """

    times: np.ndarray
    poses: np.ndarray
    vel: np.ndarray
    cov: np.ndarray
    gyro_bias: np.ndarray
    acc_bias: np.ndarray
    steps: np.ndarray
    step_cov: np.ndarray
    init: str
    sigma_source: str


#: The trajectories :func:`filter_comparison` scores, in order.
FILTER_ROWS = ("filter", "network (chained)", "IMU alone", "standing still")
#: What :func:`filter_comparison`'s metrics are (printed under its tables).
FILTER_METRICS_NOTE = (
    "ATE: RMS of the position errors after the rigid (rotation and translation, no scale) "
    "alignment of the whole trajectory to the truth; RTE 60 s: RMS over every start of the "
    "position drift 60 s later with the start pose aligned to the truth (n/a when shorter); "
    "RTE 100 m (driving): the same over 100 m of path; NEES: the mean over the poses after "
    "the first of e^T P^-1 e, e the pose error [dθ, dp] and P its covariance (6 when the "
    "filter is consistent; n/a without a covariance). Every row starts at the first true "
    "pose; 'IMU alone' is the filter without network updates, 'standing still' the first pose "
    "held.")


def pose_nees(result: FilterResult, rot, pos) -> float:
    """Mean NEES (6 when consistent) of a :class:`FilterResult`'s poses after the first
    against the true ``rot`` (P, 3, 3), ``pos`` (P, 3) at the same times."""
    from pidio_jax import filter as flt

    if result.poses.shape[0] < 2:
        return float("nan")
    err = flt.pose_error(result.poses[1:, :3, :3], result.poses[1:, :3, 3], rot[1:], pos[1:])
    return float(np.mean(np.asarray(flt.nees(err, flt.pose_covariance(result.cov[1:])))))


def filter_comparison(predictor: Predictor, t, gyro, acc, rot, pos, *, driving: bool = False,
                      check_inputs: bool = True) -> tuple[FilterResult, dict]:
    """The filter against the chained network, the IMU alone and standing still on a recording
    with truth.

    Args:
      predictor: the model.
      t: (M,) s; gyro: (M, 3) rad/s; acc: (M, 3) m/s^2; rot: (M, 3, 3), pos: (M, 3) the
        world-from-body truth at every sample.
      driving: also the RTE over 100 m (:func:`pidio_jax.evaluation.trajectory_errors`).

    Returns:
      ``(result, rows)``: the filter's :class:`FilterResult` (from the first true pose) and
      ``{row: {"ate", "rte_60s"[, "rte_100m"], "nees"}}`` (m; NEES dimensionless, NaN for the
      network and standing still) of :data:`FILTER_ROWS`, all starting at the first true pose
      (:data:`FILTER_METRICS_NOTE`); rows empty when there is no whole window.
    """
    res, imu, trajectories, gt = filter_trajectories(predictor, t, gyro, acc, rot, pos,
                                                     check_inputs=check_inputs)
    if not res.times.size:
        return res, {}
    nan = float("nan")
    nees = {"filter": pose_nees(res, gt[:, :3, :3], gt[:, :3, 3]),
            "IMU alone": pose_nees(imu, gt[:, :3, :3], gt[:, :3, 3])}
    rows = {name: {**evaluation.trajectory_errors(poses, gt, res.times, driving=driving),
                   "nees": nees.get(name, nan)} for name, poses in trajectories.items()}
    return res, rows


def filter_trajectories(predictor: Predictor, t, gyro, acc, rot, pos, *,
                        check_inputs: bool = True):
    """The four trajectories :func:`filter_comparison` scores, from the first true pose.

    Returns:
      ``(result, imu, {row: poses (P, 4, 4)} of FILTER_ROWS, truth (P, 4, 4))``: the filter's
      and the IMU alone's :class:`FilterResult` (empty, with the rest None, when there is no
      whole window).
    """
    start = evaluation.start_pose(types.SimpleNamespace(rot=rot, pos=pos), 0)
    init = dict(truth_rot=start[:3, :3], truth_pos=start[:3, 3])
    res = predictor.filter(t, gyro, acc, check_inputs=check_inputs, **init)
    if not res.times.size:
        return res, None, None, None
    idx = np.arange(res.poses.shape[0]) * predictor.chunk
    gt = np.tile(np.eye(4), (idx.size, 1, 1))
    gt[:, :3, :3] = np.asarray(rot, np.float64)[idx]
    gt[:, :3, 3] = np.asarray(pos, np.float64)[idx]
    _, chain = predictor.trajectory(t, gyro, acc, check_inputs=False)
    imu = predictor.filter(t, gyro, acc, check_inputs=False, imu_only=True, **init)
    still = np.broadcast_to(start, res.poses.shape)
    poses = (res.poses, start @ chain, imu.poses, still)
    return res, imu, dict(zip(FILTER_ROWS, poses, strict=True)), gt


#: The key of the filter's rows in a workdir's ``results.json`` (:func:`evaluate_filter`).
FILTER_RESULTS_KEY = "filter"


def evaluate_filter(workdir: str, which: str | None = None, *, write: bool = True) -> dict:
    """:func:`filter_comparison` on every test sequence of a workdir (its config's ``filter``
    block; the evaluated checkpoint ``which``, default the config's ``eval_checkpoint``).

    Returns:
      a dict with ``sequences`` ({name: rows}), ``average`` (the rows' mean over the
      sequences, NaN dropped), ``init`` ("truth"), ``sigma_source`` ("head" or "fixed"),
      ``step`` and ``files``, rows as :func:`filter_comparison`'s; with ``write`` a top-down
      plot of the four trajectories
      and the truth per sequence (``plots/filter_<seq>.png``), and the dict stored under
      :data:`FILTER_RESULTS_KEY` in the workdir's ``results.json`` (written atomically, the
      other keys kept).
    """
    from pidio_jax import data, fileio
    from pidio_jax import workdir as wd

    config = wd.load_valid_config(workdir)
    config.data.cache_dir = fileio.environment_cache_dir()
    predictor = load_predictor(workdir, str(which or config.eval_checkpoint))
    driving = config.data.domain == "driving"
    per_seq, source = {}, ""
    files = []
    for seq in data.load_splits(config.data)["test"]:
        res, imu, trajectories, gt = filter_trajectories(
            predictor, seq.t, seq.gyro, seq.acc, seq.rot, seq.pos, check_inputs=False)
        if not res.times.size:
            continue
        nan = float("nan")
        nees = {"filter": pose_nees(res, gt[:, :3, :3], gt[:, :3, 3]),
                "IMU alone": pose_nees(imu, gt[:, :3, :3], gt[:, :3, 3])}
        per_seq[seq.name] = {
            name: {**evaluation.trajectory_errors(poses, gt, res.times, driving=driving),
                   "nees": nees.get(name, nan)} for name, poses in trajectories.items()}
        source = res.sigma_source
        if write:
            from pidio_jax import evaluation_io

            path = os.path.join(workdir, "plots", f"filter_{seq.name.replace('/', '_')}.png")
            evaluation_io.plot_trajectories(path, trajectories, gt, f"{seq.name}: filter")
            files.append(path)
    out = {"sequences": per_seq, "average": average_rows(per_seq), "init": "truth",
           "sigma_source": source,
           "step": int(predictor.info["step"]), "files": files}
    path = os.path.join(workdir, "results.json")
    if write and os.path.isfile(path):
        results = fileio.read_json(path)
        results[FILTER_RESULTS_KEY] = out
        fileio.write_json(path, results)
    return out


def average_rows(per_seq: dict) -> dict:
    """The mean over the sequences of :func:`filter_comparison`'s rows ``{sequence: {row:
    {metric: value}}}``: ``{row: {metric: mean}}`` for each of :data:`FILTER_ROWS`, the
    non-finite values dropped (NaN where a metric has none)."""
    average = {}
    for row in FILTER_ROWS:
        keys = next(iter(per_seq.values()))[row] if per_seq else {}
        average[row] = {}
        for k in keys:
            vals = np.array([r[row][k] for r in per_seq.values()], np.float64)
            vals = vals[np.isfinite(vals)]
            average[row][k] = float(vals.mean()) if vals.size else float("nan")
    return average


def check_rate(rate_hz: float, model_rate_hz: float) -> None:
    """Raises :class:`RecordingError` naming both rates when a recording's rate is more than
    :data:`RATE_TOLERANCE` off the model's (:meth:`Predictor.to_model_rate` resamples it)."""
    if abs(rate_hz - model_rate_hz) > RATE_TOLERANCE * model_rate_hz:
        raise RecordingError(
            f"the recording is sampled at {rate_hz:.4g} Hz but the model was trained at "
            f"{model_rate_hz:.4g} Hz (resample it to the model's rate: "
            "Predictor.to_model_rate, pidio_jax.resample)")


def _moved(poses: np.ndarray, initial_pose) -> np.ndarray:
    if initial_pose is None:
        return poses
    start = np.asarray(initial_pose, np.float64)
    if start.shape != (4, 4):
        raise RecordingError(f"initial_pose must be (4, 4), got {start.shape}")
    return start @ poses


class Stream:
    """Streaming prediction: :meth:`push` blocks of samples of any size, get poses as windows
    complete.

    Each push checks its samples (shapes, finite, increasing times, also across pushes) and
    each completed window its rate (median interval, :func:`check_rate`). The poses equal
    :meth:`Predictor.trajectory` on all the samples pushed so far (same windows, same
    function, same chaining; the test suite checks this bit for bit). A window of N samples is
    complete once the sample after it has arrived (its end time and last interval); the push
    that completes it runs the network on one :attr:`Predictor.batch`. Its latency,
    measured with ``python -m experiments.benchmark_predict`` for paper-sized models on a
    2-core AMD EPYC VM: 10-21 ms with the default batch (docs/using_a_model.md, measured on a
    shared box); the first push that completes a window also compiles (seconds).

    ``Predictor.stream(filter=True)`` is a :class:`FilterStream`: the error-state EKF over the
    same windows as they complete, its outputs those of :meth:`Predictor.filter`.

    Attributes:
      times, poses: everything completed so far, as ``trajectory`` returns it.
    """

    def __init__(self, predictor: Predictor, initial_pose=None):
        self._p = predictor
        self._initial = None if initial_pose is None else np.asarray(initial_pose, np.float64)
        _moved(np.eye(4)[None], self._initial)  # checks its shape
        self._t = np.zeros(0)
        self._g = np.zeros((0, 3))
        self._a = np.zeros((0, 3))
        self._last = None  # chained pose (from the identity) at the last window's end
        self._times, self._poses = [], []

    @property
    def times(self) -> np.ndarray:
        return np.concatenate(self._times) if self._times else np.zeros(0)

    @property
    def poses(self) -> np.ndarray:
        return np.concatenate(self._poses) if self._poses else np.zeros((0, 4, 4))

    def _append(self, t, gyro, acc) -> tuple[tuple, np.ndarray]:
        """Checks and keeps a push's samples; returns :meth:`Predictor._streams` of the kept
        samples (the completed windows' starts, their rates checked)."""
        t = np.atleast_1d(np.asarray(t, np.float64))
        gyro = np.asarray(gyro, np.float64).reshape(-1, 3)
        acc = np.asarray(acc, np.float64).reshape(-1, 3)
        if t.ndim != 1 or gyro.shape != (t.size, 3) or acc.shape != (t.size, 3):
            raise RecordingError(f"push expects t (m,), gyro (m, 3), acc (m, 3); got t "
                                 f"{t.shape}, gyro {gyro.shape}, acc {acc.shape}")
        # the checks see the last kept sample too, so the clock is checked across pushes
        keep = min(1, self._t.size)
        t_all = np.concatenate([self._t[self._t.size - keep :], t])
        if t.size:
            self._p.check_recording(t_all, np.concatenate([self._g[self._g.shape[0] - keep :],
                                                           gyro]),
                                    np.concatenate([self._a[self._a.shape[0] - keep :], acc]),
                                    rate=False)
        self._t = np.concatenate([self._t, t])
        self._g = np.concatenate([self._g, gyro])
        self._a = np.concatenate([self._a, acc])
        streams, starts = self._p._streams(self._t, self._g, self._a)
        n = self._p.window
        for k in starts:  # the rate of each completed window
            d = np.asarray(streams[2][k : k + n], np.float64)
            check_rate(1.0 / float(np.median(d)), self._p.rate_hz)
        return streams, starts

    def push(self, t, gyro, acc) -> tuple[np.ndarray, np.ndarray]:
        """Adds samples ``t (m,) s, gyro (m, 3) rad/s, acc (m, 3) m/s^2`` (m >= 0).

        Returns:
          ``(times, poses)`` completed by this push (empty when no window completed); the first
          window's also holds the initial pose at the recording's first time. All pushes'
          outputs together are :attr:`times`, :attr:`poses`.
        """
        streams, starts = self._append(t, gyro, acc)
        if not starts.size:
            return np.zeros(0), np.zeros((0, 4, 4))
        rel = evaluation.chain_windows(self._p._rel(streams, starts))[0].reshape(-1, 4, 4)
        first = self._last is None
        chain = metrics.chain_relative_poses(rel, None if first else self._last)
        times = evaluation.trajectory_times(types.SimpleNamespace(t=self._t), starts,
                                            self._p.window, self._p.chunk)
        if not first:  # the previous push's last pose starts this one's chain
            chain, times = chain[1:], times[1:]
        self._last = chain[-1]
        out = (times, _moved(chain, self._initial))
        self._times.append(out[0])
        self._poses.append(out[1])
        cut = int(starts[-1]) + self._p.window  # the next window starts at this end sample
        self._t, self._g, self._a = self._t[cut:], self._g[cut:], self._a[cut:]
        return out


#: Samples a static alignment averages (:meth:`Predictor.filter`, :class:`FilterStream`).
ALIGN_SAMPLES = 100


class FilterStream(Stream):
    """Streaming filter: :meth:`push` blocks of samples of any size, get the error-state EKF's
    poses, covariances and biases as windows complete (``Predictor.stream(filter=True)``).

    Samples are checked as :class:`Stream` checks them. Each completed window runs the network
    (one :attr:`Predictor.batch`, as :class:`Stream`) and then the filter over its K steps
    (:func:`pidio_jax.filter.filter_continue`, one compiled shape): propagation over each
    step's chunk with the model's integrator, preintegrated at the initial state's biases, and
    the update with the step, its Σ the head's or the workdir's fixed Σ
    (:meth:`Predictor.step_sigma`). The state is carried from window to window, so the
    outputs equal :meth:`Predictor.filter` on all the samples pushed so far (the same
    network steps bit for bit, the filter the same equations in other scan lengths: the test
    suite checks poses, covariances and biases in float64 to 1e-9 relative).

    It needs the IMU samples only. The initial state is ``initial_pose`` (the truth at the
    first sample, ``init == "truth"``) or, without one, a static alignment from the first
    :data:`ALIGN_SAMPLES` samples (``"static alignment"``: the filter's outputs wait until
    they have arrived; :meth:`Predictor.filter` aligns on fewer only when the whole recording's
    windows hold fewer).

    Attributes:
      result: everything completed so far, a :class:`FilterResult` as ``Predictor.filter``
        returns it; ``times``, ``poses`` its times and poses.
    """

    def __init__(self, predictor: Predictor, initial_pose=None, *, initial_velocity=None,
                 params=None, float64: bool = True):
        super().__init__(predictor, None)
        from pidio_jax import filter as flt

        self._flt = flt
        self._truth = None
        if initial_pose is not None:
            start = np.asarray(initial_pose, np.float64)
            if start.shape != (4, 4):
                raise RecordingError(f"initial_pose must be (4, 4), got {start.shape}")
            self._truth = (start[:3, :3], start[:3, 3])
        if initial_velocity is not None:
            initial_velocity = np.asarray(initial_velocity, np.float64)
            if initial_velocity.shape != (3,):
                raise RecordingError(
                    f"initial_velocity must be (3,), got {initial_velocity.shape}")
        self._vel0 = initial_velocity
        self._params = predictor.filter_params() if params is None else params
        self._float64 = bool(float64)
        self._head = getattr(predictor.model, "uncertainty", "none") == "diagonal"
        self._fixed = None if self._head else predictor.step_sigma()
        self._align = np.zeros((0, 3))  # the first ALIGN_SAMPLES acc samples
        self._state = None  # the filter's state at the next window's start
        self._lin = None  # the linearisation biases (the initial state's)
        self._init = self._source = ""
        self._parts: list[FilterResult] = []

    @property
    def result(self) -> FilterResult:
        parts = self._parts or [_empty_filter_result()]
        cat = {k: np.concatenate([getattr(r, k) for r in parts])
               for k in FilterResult._fields if k not in ("init", "sigma_source")}
        return FilterResult(**cat, init=parts[-1].init, sigma_source=parts[-1].sigma_source)

    @property
    def times(self) -> np.ndarray:
        return self.result.times

    @property
    def poses(self) -> np.ndarray:
        return self.result.poses

    def push(self, t, gyro, acc) -> FilterResult:
        """Adds samples ``t (m,) s, gyro (m, 3) rad/s, acc (m, 3) m/s^2`` (m >= 0).

        Returns:
          the :class:`FilterResult` of the steps completed by this push (P poses after its S
          updates, ``P == S``, empty when none completed; the first one also holds the initial
          state at the recording's first time, ``P == S + 1``; ``init`` and ``sigma_source``
          are set from the first update on). All pushes' outputs together are
          :attr:`result`.
        """
        flt = self._flt
        before = self._t.size
        streams, starts = self._append(t, gyro, acc)
        if self._align.shape[0] < ALIGN_SAMPLES:
            new = self._a[before:]
            self._align = np.concatenate([self._align, new[: ALIGN_SAMPLES
                                                           - self._align.shape[0]]])
        if not starts.size or (self._state is None and self._truth is None
                               and self._align.shape[0] < ALIGN_SAMPLES):
            return _empty_filter_result(self._init, self._source)
        p, n, k = self._p, self._p.window, self._p.steps
        xi, log_sigma = p._steps(streams, starts, self._head)
        if self._head:
            sigma, source = p.step_sigma(log_sigma)
        else:
            sigma, source = self._fixed
            sigma = np.broadcast_to(sigma, (xi.shape[0], 6, 6))
        first = self._state is None
        with jax.enable_x64(self._float64):
            dtype = jnp.float64 if self._float64 else jnp.float32
            if first:
                truth = self._truth or (None, None)
                self._state, self._init = flt.initial_state(
                    self._params, rot=truth[0], pos=truth[1], vel=self._vel0, acc=self._align,
                    align_samples=ALIGN_SAMPLES, dtype=dtype)
                self._lin = (self._state.gyro_bias, self._state.acc_bias)
            params = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), self._params)
            gravity = jnp.asarray(flt.GRAVITY, dtype)
            states = [jax.tree_util.tree_map(lambda x: x[None], self._state)] if first else []
            for w, s in enumerate(starts):
                sl = slice(int(s), int(s) + n)
                args = (jnp.asarray(x[sl], dtype) for x in (self._g, self._a,
                                                            np.diff(self._t)))
                self._state, out = flt.filter_continue_jit(
                    self._state, *args, jnp.asarray(xi[w * k : (w + 1) * k], dtype),
                    jnp.asarray(sigma[w * k : (w + 1) * k], dtype), jnp.ones(k, bool), params,
                    *self._lin, chunk=p.chunk, method=p.filter_method, gravity=gravity)
                states.append(out.state)
            st = jax.tree_util.tree_map(lambda *x: np.asarray(np.concatenate(x), np.float64),
                                        *states)
        idx = (starts[:, None] + p.chunk * np.arange(1, k + 1)[None]).reshape(-1)
        if first:
            idx = np.concatenate([[0], idx])
        poses = np.tile(np.eye(4), (st.rot.shape[0], 1, 1))
        poses[:, :3, :3], poses[:, :3, 3] = st.rot, st.pos
        out = FilterResult(self._t[idx], poses, st.vel, st.cov, st.gyro_bias, st.acc_bias,
                           np.asarray(xi, np.float64), np.array(sigma, np.float64),
                           self._init, source)
        self._source = source
        self._parts.append(out)
        cut = int(starts[-1]) + n  # the next window starts at this end sample
        self._t, self._g, self._a = self._t[cut:], self._g[cut:], self._a[cut:]
        return out


def _empty_filter_result(init: str = "", sigma_source: str = "") -> FilterResult:
    return FilterResult(np.zeros(0), np.zeros((0, 4, 4)), np.zeros((0, 3)),
                        np.zeros((0, 15, 15)), np.zeros((0, 3)), np.zeros((0, 3)),
                        np.zeros((0, 6)), np.zeros((0, 6, 6)), init, sigma_source)


#: The first word of an exported file's header line (``experiments.export``) and its version.
EXPORT_MAGIC, EXPORT_VERSION = b"pidio-jaxexport", b"1"


def pack_exported(payload: bytes) -> bytes:
    """The file ``experiments.export`` writes for a serialised ``jax.export.Exported``: a header
    line ``pidio-jaxexport 1 <payload bytes> <sha256 of the payload, hex>``, then ``payload``."""
    digest = hashlib.sha256(payload).hexdigest().encode()
    return b" ".join([EXPORT_MAGIC, EXPORT_VERSION, str(len(payload)).encode(), digest]) \
        + b"\n" + payload


def load_exported(path):
    """The ``jax.export.Exported`` of a file ``experiments.export`` wrote, its size and sha256
    digest checked against its header before it is deserialised (the loader of
    docs/using_a_model.md; it needs only hashlib and jax).

    Raises:
      ValueError: the file is not one ``experiments.export`` writes, or it is damaged (a
        changed byte, a truncation), naming it.
    """
    with open(path, "rb") as f:
        head, payload = f.readline(200).split(), f.read()
    if len(head) != 4 or head[:2] != [EXPORT_MAGIC, EXPORT_VERSION]:
        raise ValueError(f"{path}: not a file written by experiments.export")
    if head[2] != str(len(payload)).encode() or \
            head[3] != hashlib.sha256(payload).hexdigest().encode():
        raise ValueError(f"{path}: damaged (size or sha256 digest differs from its header)")
    return jax.export.deserialize(payload)


def load_predictor(workdir: str, which: str | int = "best", *, batch: int = BATCH) -> Predictor:
    """The :class:`Predictor` of a workdir's checkpoint.

    Args:
      workdir: a workdir written by ``python -m experiments.train``, or ``pretrained:NAME``
        (a model shipped in the package, :mod:`pidio_jax.pretrained`).
      which: "best", "latest" or a step number (as :func:`pidio_jax.checkpoint.load_model`).
      batch: :attr:`Predictor.batch`.

    Raises:
      WorkdirError: no config, no checkpoint, or the asked one does not restore; an unknown
        shipped model or one whose files differ from the package's manifest.
    """
    workdir = pretrained.resolve(workdir)
    model, info, config = _load_model(workdir, which)
    return Predictor(model=model, info=info, rate_hz=_model_rate(config), batch=int(batch),
                     workdir=workdir)
