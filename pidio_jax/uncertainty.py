"""The covariance of a model's se(3) steps: predicted by its head, or fixed from its residuals.

Every model gets a covariance of its steps, so that every model can be scored (and filtered)
the same way:

- a model with the covariance head (``model.uncertainty="diagonal"``) predicts one per step,
  ``Σ_i = diag(σ_i²)`` (:class:`pidio_jax.models.IONet`);
- every model also has a fixed Σ, the second moment ``E[Φ Φ^T]`` of its validation residuals
  ``Φ = Log(T*^-1 Exp(ξ))`` (the geodesic error twists of :func:`pidio_jax.losses.
  se3_geodesic_error`, ``[rho (m), phi (rad)]`` per step), estimated for the checkpoint
  evaluated (``config.eval_checkpoint``) at the end of training and stored in the workdir's
  :data:`FIXED_SIGMA_FILE` under its step. By construction the validation residuals' mean NEES
  under it is 6. A workdir trained without it (or an evaluation of another checkpoint) gets it
  computed on first use, with a warning saying so, and stored.

:file:`fixed_sigma.json`: ``{"steps": {"<step>": {"sigma": (6, 6) nested lists, "windows":
W, "residuals": N}}, "components": [...]}``.
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np
from absl import logging

from pidio_jax import checkpoint as ckpt
from pidio_jax import distributed, fileio, losses, steps
from pidio_jax.errors import WorkdirError

#: The workdir file of the fixed Σ of each evaluated checkpoint.
FIXED_SIGMA_FILE = "fixed_sigma.json"
#: The components of a step's residual and covariance, in order.
COMPONENTS = ("rho_x", "rho_y", "rho_z", "phi_x", "phi_y", "phi_z")


def residuals(model, windows, index, mode: str, batch_size: int) -> tuple[np.ndarray, ...]:
    """Residuals of a model on the windows ``index`` of a :class:`pidio_jax.data.Windows`.

    Args:
      model: a :class:`pidio_jax.models.IONet` (deterministic: dropout off).
      windows: the windows; ``index`` (W,) the ones used.
      mode: the config's input mode.
      batch_size: windows per jitted call.

    Returns:
      ``(phi, log_sigma)``: (W * S, 6) float64 error twists ``Log(T*^-1 Exp(ξ))`` of every
      step, and their predicted log standard deviations (W * S, 6), or None without the head.
    """
    from flax import nnx

    index = np.asarray(index)
    pi_layer = bool(model.pi_layer)
    streams = jax.device_put(steps.make_streams(windows, index, mode, pi_layer=pi_layer))
    layout = steps.layout_for(windows, mode, pi_layer=pi_layer)
    graphdef, state = nnx.split(model)
    head = model.uncertainty == "diagonal"

    @jax.jit
    def step(state, streams, idx):
        batch = steps.gather_batch(streams, layout, idx)
        m = nnx.merge(graphdef, state)
        out = m(batch.x, deterministic=True, log_sigma=head)
        xi, log_sigma = out if head else (out, jnp.zeros_like(out))
        return losses.se3_geodesic_error(xi, batch.y), log_sigma

    phis, sigmas = [], []
    for s in range(0, index.size, batch_size):
        idx = np.arange(s, min(s + batch_size, index.size), dtype=np.int32)
        phi, log_sigma = step(state, streams, idx)
        phis.append(np.asarray(phi, np.float64).reshape(-1, 6))
        sigmas.append(np.asarray(log_sigma, np.float64).reshape(-1, 6))
    if not phis:
        return np.zeros((0, 6)), (np.zeros((0, 6)) if head else None)
    return np.concatenate(phis), (np.concatenate(sigmas) if head else None)


def second_moment(phi) -> np.ndarray:
    """``E[Φ Φ^T]`` (6, 6) float64 of residuals (N, 6), N >= 1 (ValueError otherwise)."""
    phi = np.asarray(phi, np.float64)
    if phi.ndim != 2 or phi.shape[1] != 6 or not len(phi):
        raise ValueError(f"residuals must be (N, 6) with N >= 1, got {phi.shape}")
    return phi.T @ phi / len(phi)


def _read(workdir: str) -> dict:
    path = os.path.join(workdir, FIXED_SIGMA_FILE)
    if not os.path.exists(path):
        return {"steps": {}}
    try:
        d = fileio.read_json(path)
    except Exception as e:  # a damaged file is recomputed, as a missing one
        logging.warning("%s cannot be read (%s); the fixed Σ is computed again", path, e)
        return {"steps": {}}
    return d if isinstance(d.get("steps"), dict) else {"steps": {}}


def stored_sigma(workdir: str, step: int) -> np.ndarray | None:
    """The fixed Σ (6, 6) of checkpoint ``step`` stored in ``workdir``, or None."""
    entry = _read(workdir)["steps"].get(str(int(step)))
    if not isinstance(entry, dict):
        return None
    sigma = np.asarray(entry.get("sigma"), np.float64)
    return sigma if sigma.shape == (6, 6) and np.all(np.isfinite(sigma)) else None


def compute_fixed_sigma(workdir: str, model, step: int, config, arrays: dict | None = None,
                        *, write: bool | None = None) -> np.ndarray:
    """The fixed Σ of ``model`` (checkpoint ``step``) from its validation residuals, stored
    in ``workdir`` (by the primary process, or as ``write`` says).

    Args:
      arrays: :func:`pidio_jax.data.training_arrays` of ``config`` if already loaded (the
        validation windows and the subset the run validated on).

    Returns:
      (6, 6) float64 Σ.
    """
    from pidio_jax import data

    if arrays is None:
        arrays = data.training_arrays(config)
    phi, _ = residuals(model, arrays["val"], arrays["val_index"], config.mode,
                       int(config.eval_batch_size))
    sigma = second_moment(phi)
    write = distributed.is_primary() if write is None else bool(write)
    if write:
        d = _read(workdir)
        d["steps"][str(int(step))] = {"sigma": sigma.tolist(),
                                      "windows": int(np.asarray(arrays["val_index"]).size),
                                      "residuals": int(len(phi))}
        d["components"] = list(COMPONENTS)
        fileio.write_json(os.path.join(workdir, FIXED_SIGMA_FILE), d)
    return sigma


def fixed_sigma(workdir: str, model, step: int, config, *, write: bool | None = None
                ) -> np.ndarray:
    """The stored fixed Σ of checkpoint ``step``, or (with a warning saying so) computed now
    from the validation residuals and stored (:func:`compute_fixed_sigma`)."""
    sigma = stored_sigma(workdir, step)
    if sigma is not None:
        return sigma
    logging.warning("%s holds no fixed Σ of checkpoint step %d (trained before it was stored, "
                    "or another checkpoint): computing it from the validation residuals now",
                    workdir, step)
    return compute_fixed_sigma(workdir, model, step, config, write=write)


def store_after_training(workdir: str, config, arrays: dict) -> np.ndarray | None:
    """At the end of a run: the fixed Σ of the checkpoint ``config.eval_checkpoint`` names,
    stored in ``workdir``; None when the run wrote no checkpoint. Every process calls it (the
    restore is collective); the primary one writes."""
    if not ckpt.checkpoint_steps(workdir):
        return None
    try:
        model, info = ckpt.load_model(workdir, which=str(config.eval_checkpoint))
    except WorkdirError as e:
        logging.warning("no fixed Σ stored: %s", e)
        return None
    return compute_fixed_sigma(workdir, model, info["step"], config, arrays)



# ------------------------------------------------------------------------------ the report


def step_residuals(rel_pred, rel_gt) -> np.ndarray:
    """(N, 6) float64 error twists ``Log(T*^-1 T)`` of predicted and true step poses
    (..., 4, 4), flattened over the leading dimensions."""
    from pidio_jax import lie

    pred = jnp.asarray(np.asarray(rel_pred).reshape(-1, 4, 4), jnp.float32)
    gt = jnp.asarray(np.asarray(rel_gt).reshape(-1, 4, 4), jnp.float32)
    return np.asarray(lie.se3_log(lie.se3_inverse(gt) @ pred), np.float64)


def calibration_report(per_sequence: dict, *, source: str, step: int | None = None) -> dict:
    """The calibration of a model's covariance on its test steps.

    Args:
      per_sequence: {name: (phi (N, 6) residuals, cov)} with ``cov`` (N, 6, 6) or (6, 6), the
        covariance of each residual (m², rad²).
      source: "head" (predicted per step) or "fixed" (from the validation residuals).
      step: the checkpoint whose fixed Σ it is (``source="fixed"``).

    Returns:
      ``{"source", "step", "nees" (mean over all steps; 6 when calibrated), "nees_expected",
      "steps", "levels", "expected" (the Gaussian shares within each level), "components",
      "coverage" {component: [share within each level]}, "sequences" {name: {"nees",
      "steps"}}}``: the JSON of ``results.json``'s ``"uncertainty"``.
    """
    from pidio_jax import metrics

    levels = metrics.COVERAGE_LEVELS
    seqs, all_e, all_n, all_s = {}, [], [], []
    for name, (phi, cov) in per_sequence.items():
        phi = np.asarray(phi, np.float64)
        cov = np.broadcast_to(np.asarray(cov, np.float64), phi.shape[:-1] + (6, 6))
        n = metrics.nees(phi, cov)
        seqs[name] = {"nees": float(n.mean()) if len(n) else None, "steps": int(len(n))}
        all_e.append(phi)
        all_n.append(n)
        all_s.append(np.sqrt(np.diagonal(cov, axis1=-2, axis2=-1)))
    e, n, s = (np.concatenate(a) for a in (all_e, all_n, all_s))
    cover = metrics.coverage(e, s, levels)
    return {
        "source": source, "step": step, "nees": float(n.mean()), "nees_expected": 6,
        "steps": int(len(n)), "levels": list(levels),
        "expected": metrics.expected_coverage(levels).tolist(), "components": list(COMPONENTS),
        "coverage": {c: cover[:, k].tolist() for k, c in enumerate(COMPONENTS)},
        "sequences": seqs,
        "curve": _curve(e, s),
    }


def _curve(e: np.ndarray, s: np.ndarray) -> dict:
    """The expected and observed coverage of every component at 0 .. 4 σ (the figure's)."""
    from pidio_jax import metrics

    grid = np.round(np.linspace(0.0, 4.0, 41), 6)
    obs = metrics.coverage(e, s, grid)
    return {"sigmas": grid.tolist(), "expected": metrics.expected_coverage(grid).tolist(),
            "observed": {c: obs[:, k].tolist() for k, c in enumerate(COMPONENTS)}}
