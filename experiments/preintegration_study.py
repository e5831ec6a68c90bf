"""Where accurate preintegration matters: physics, no learning.

For each IMU rate (default 200 / 100 / 50 / 20 / 10 Hz) and horizon (default 0.1 / 1 / 2 s), the
state at the end of the horizon is predicted from the *true* initial state by Forster's and by
the accurate preintegration (``pidio_jax.preintegrate`` + ``pidio_jax.predict``, float64), and
compared with the truth. The table gives the median over many start points of the test
sequences of the rotation (deg), velocity (m/s) and position (m) errors, per method, and the
relative gain of the accurate method, ``(Forster - accurate) / Forster``.

    python -m experiments.preintegration_study --domain=synthetic_driving \
        --out=runs/preintegration_study/synthetic_driving [--size=medium --sampling=point]
    python -m experiments.preintegration_study --domain=synthetic_handheld
    python -m experiments.preintegration_study --domain=synthetic_aggressive
    EUROC_ROOT=/data/euroc python -m experiments.preintegration_study --domain=euroc
    python -m experiments.preintegration_study --domain=euroc --config.data.root=/data/euroc

Writes ``results.md``, ``results.json`` and ``errors_vs_rate.png`` (error vs rate per horizon,
both methods) to ``--out`` (default ``runs/preintegration_study/<domain>``, with
``_average`` appended for ``--sampling=average``). The default run
(medium synthetic size, at most 2000 start points) takes about a minute on 2 CPU cores, most of
it compiling one ``preintegrate`` per window shape.

The truth-rate signal of each domain (see :class:`Track`):

* synthetic domains: the generator's internal 1 kHz signal (``simulate_sequence(...,
  return_internal=True)``) of the domain's test sequences (same seed, index, duration as
  ``generate_domain(size=--size)``). Body rate and specific force are held constant over each
  1 ms sub-step and the truth is exact. The inputs are the *noise-free* ones (no white noise, no
  bias): the study measures the discretisation error of the two methods alone.
* euroc: the 200 Hz ADIS16448 samples of the test sequences (MH_04, MH_05, V1_03, V2_03) with
  the ground-truth biases (``meta["gyro_bias"]``, ``meta["acc_bias"]``, per sample) subtracted;
  the truth is the reader's (interpolated to the IMU instants). Real sensor noise remains.
  Rates above 200 Hz cannot be made and are skipped with a note.

Subsampling to a rate r (``--sampling``; factor f = native rate / r, an integer):

* ``point`` (default): sample k at rate r is the native sample f k, held over the interval
  [t_{fk}, t_{f(k+1)}) (zero-order hold), as the synthetic generator makes its 100 Hz IMU from
  the 1 kHz signal (sample k = sub-step 10 k).
* ``average``: sample k is the time-weighted mean of the native samples f k .. f k + f - 1
  (the increment of an integrating sensor, divided by the interval).

Which matters: with point samples, the inputs' change within an interval (vibration, hand
jitter: jerks of ~15-20 m/s^3 here) makes an input error of first order in dt that both methods
share; with averaged samples that error is of second order, and Forster's neglect of the
rotation of the specific force within a sample (~ theta |f| dt / 2 per sample,
theta = |omega| dt) is the leading error, which the accurate method removes. Both methods use
the same rotation update Exp(omega dt), so their rotation errors are identical.

Start points lie on a common grid (every ``--spacing`` s, default 0.1 s, a sample instant at
every rate), each leaving room for the longest horizon, thinned evenly to ``--max_starts``
over all test sequences; the same start points serve every rate, horizon and method.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import sys
import time
from collections.abc import Callable, Sequence

import numpy as np

from pidio_jax import constants, schema
from pidio_jax.errors import UserError

DOMAINS = ("synthetic_driving", "synthetic_handheld", "synthetic_aggressive", "euroc")
METHODS = ("forster", "accurate")
QUANTITIES = (("rot", "deg"), ("vel", "m/s"), ("pos", "m"))
GRAVITY = np.array([0.0, 0.0, -constants.STANDARD_GRAVITY])


# --------------------------------------------------------------------------------------------
# Truth-rate signals
# --------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Track:
    """A truth-rate IMU signal with its truth (M steps, M + 1 instants).

    Attributes:
      name: sequence name.
      rate_hz: nominal native rate (1000 for the synthetic internal signal, 200 for EuRoC).
      t: (M+1,) s, instants; step j is [t_j, t_{j+1}).
      gyro: (M, 3) rad/s body rate held over step j (bias-free).
      acc: (M, 3) m/s^2 body specific force held over step j (gravity included, bias-free).
      rot: (M+1, 3, 3) world-from-body rotation at t_j.
      vel: (M+1, 3) m/s world velocity at t_j.
      pos: (M+1, 3) m world position at t_j.
    """

    name: str
    rate_hz: float
    t: np.ndarray
    gyro: np.ndarray
    acc: np.ndarray
    rot: np.ndarray
    vel: np.ndarray
    pos: np.ndarray

    def __post_init__(self):
        m = self.gyro.shape[0]
        want = {"t": (m + 1,), "gyro": (m, 3), "acc": (m, 3), "rot": (m + 1, 3, 3),
                "vel": (m + 1, 3), "pos": (m + 1, 3)}
        for key, shape in want.items():
            if getattr(self, key).shape != shape:
                raise ValueError(f"Track {self.name!r}: {key} has shape "
                                 f"{getattr(self, key).shape}, want {shape}")
        if not np.all(np.diff(self.t) > 0):
            raise ValueError(f"Track {self.name!r}: times must increase")

    @property
    def steps(self) -> int:
        return int(self.gyro.shape[0])


def synthetic_tracks(domain: str, size="medium", seed: int = 0) -> list[Track]:
    """The 1 kHz noise-free internal signals of a synthetic domain's test sequences.

    The sequences are those of ``generate_domain(domain, size=size, seed=seed)`` (same layout
    index, name and duration), regenerated with ``return_internal=True``.

    Args:
      domain: "driving" or "handheld".
      size: "full" | "medium" | "small" | a float duration scale.
      seed: the generation seed.
    """
    from pidio_jax.data import synthetic

    scale = schema.size_scale(size)
    out = []
    for i, (name, dur, split) in enumerate(synthetic.domain_layout(domain)):
        if split != "test":
            continue
        dur = max(dur * scale, synthetic.MIN_SEQUENCE_S)
        _, traj = synthetic.simulate_sequence(domain, dur, seed=seed, index=i, name=name,
                                              return_internal=True)
        m = traj.gyro.shape[0]
        out.append(Track(name, 1.0 / traj.dt, np.arange(m + 1) * traj.dt, traj.gyro, traj.acc,
                         traj.rot, traj.vel, traj.pos))
    return out


def sequence_track(seq, rate_hz: float | None = None) -> Track:
    """A :class:`Track` of an ImuSequence with truth and velocity (e.g. EuRoC): sample k is held
    over [t_k, t_{k+1}), so N samples make N - 1 steps; the per-sample true biases
    ``meta["gyro_bias"]`` / ``meta["acc_bias"]`` ((N, 3) or (3,)) are subtracted when present.

    Args:
      seq: ImuSequence (t (N,) s, gyro/acc (N, 3), rot (N, 3, 3), vel/pos (N, 3)).
      rate_hz: nominal rate; default ``seq.meta["rate_hz"]``.
    """
    if seq.vel is None:
        raise UserError(f"sequence {seq.name!r} has no velocity truth; the study needs it")
    gyro = seq.gyro - np.broadcast_to(seq.meta.get("gyro_bias", 0.0), seq.gyro.shape)
    acc = seq.acc - np.broadcast_to(seq.meta.get("acc_bias", 0.0), seq.acc.shape)
    rate = float(rate_hz if rate_hz is not None else seq.meta["rate_hz"])
    return Track(seq.name, rate, np.asarray(seq.t, np.float64), gyro[:-1], acc[:-1], seq.rot,
                 seq.vel, seq.pos)


def rate_factor(native_hz: float, rate_hz: float) -> int | None:
    """The subsampling factor native / rate, or None when ``rate_hz`` is above the native rate.

    Raises:
      UserError: the rate does not divide the native rate into an integer factor.
    """
    if rate_hz > native_hz * (1 + 1e-9):
        return None
    f = native_hz / rate_hz
    if abs(f - round(f)) > 1e-9:
        raise UserError(f"rate {rate_hz:g} Hz does not divide the native {native_hz:g} Hz into "
                        "an integer subsampling factor")
    return int(round(f))


def subsample(track: Track, factor: int, sampling: str = "point"):
    """The signal at 1/factor of the native rate.

    Args:
      track: the native signal (M steps).
      factor: integer subsampling factor f (K = M // f output samples).
      sampling: "point" (sample k = native sample f k, held over [t_{fk}, t_{f(k+1)})) or
        "average" (time-weighted mean of native samples f k .. f k + f - 1).

    Returns:
      (gyro (K, 3) rad/s, acc (K, 3) m/s^2, dt (K,) s); sample k starts at native instant f k.
    """
    k = track.steps // factor
    edges = np.arange(k + 1) * factor
    dt = np.diff(track.t[edges])
    if sampling == "point":
        return track.gyro[edges[:-1]], track.acc[edges[:-1]], dt
    if sampling == "average":
        h = np.diff(track.t)[:, None]
        out = []
        for x in (track.gyro, track.acc):
            c = np.concatenate([np.zeros((1, 3)), np.cumsum(x * h, axis=0)])
            out.append((c[edges[1:]] - c[edges[:-1]]) / dt[:, None])
        return out[0], out[1], dt
    raise UserError(f"unknown sampling {sampling!r}; expected 'point' or 'average'")


def start_points(tracks: Sequence[Track], max_horizon_s: float, *, spacing_s: float = 0.1,
                 max_starts: int | None = 2000) -> list[tuple[int, int]]:
    """Start points (track index, native step index) on a grid common to every rate.

    Candidates are every ``round(spacing_s * rate_hz)`` native steps from 0 whose instant plus
    ``max_horizon_s`` is within the track; ``max_starts`` of them are kept, evenly spread over
    the concatenated list (all when None or when there are fewer).
    """
    cands = []
    for i, tr in enumerate(tracks):
        grid = int(round(spacing_s * tr.rate_hz))
        if grid < 1:
            raise UserError(f"spacing {spacing_s} s is below one sample of {tr.name}")
        j = np.arange(0, tr.steps + 1, grid)
        j = j[tr.t[j] + max_horizon_s <= tr.t[-1] + 1e-9]
        cands += [(i, int(x)) for x in j]
    if not cands:
        raise UserError(f"no test sequence is longer than the horizon {max_horizon_s} s")
    if max_starts is not None and len(cands) > max_starts:
        pick = np.unique(np.linspace(0, len(cands) - 1, max_starts).round().astype(int))
        cands = [cands[p] for p in pick]
    return cands


def gather_windows(tracks: Sequence[Track], starts: Sequence[tuple[int, int]], factor: int,
                   n: int, sampling: str = "point", _cache: dict | None = None):
    """The n-sample windows at rate native / factor from each start, with the truth at both ends.

    Returns:
      dict with gyro (B, n, 3), acc (B, n, 3), dt (B, n), and rot0/rot1 (B, 3, 3), vel0/vel1
      (B, 3), pos0/pos1 (B, 3): the truth at the window's first and last instants (native
      instants j and j + n f).

    Raises:
      UserError: a start index is not a multiple of the factor (not a sample of this rate), or
        a window runs past its track.
    """
    cache = {} if _cache is None else _cache
    out = {k: [] for k in ("gyro", "acc", "dt", "rot0", "vel0", "pos0", "rot1", "vel1", "pos1")}
    for ti, j in starts:
        tr = tracks[ti]
        key = (ti, factor, sampling)
        if key not in cache:
            cache[key] = subsample(tr, factor, sampling)
        g, a, dt = cache[key]
        if j % factor:
            raise UserError(f"start {j} of {tr.name} is not a sample at factor {factor}")
        k = j // factor
        if k + n > g.shape[0]:
            raise UserError(f"window of {n} samples from {j} runs past the end of {tr.name}")
        e = j + n * factor
        for name, x in (("gyro", g[k:k + n]), ("acc", a[k:k + n]), ("dt", dt[k:k + n]),
                        ("rot0", tr.rot[j]), ("vel0", tr.vel[j]), ("pos0", tr.pos[j]),
                        ("rot1", tr.rot[e]), ("vel1", tr.vel[e]), ("pos1", tr.pos[e])):
            out[name].append(x)
    return {k: np.stack(v).astype(np.float64) for k, v in out.items()}


def rotation_angle_deg(r_a: np.ndarray, r_b: np.ndarray) -> np.ndarray:
    """Angle (deg) of r_a^T r_b for (..., 3, 3) rotations, accurate near zero:
    ||r_a - r_b||_F = 2 sqrt(2) sin(angle / 2)."""
    d = np.linalg.norm(r_a - r_b, axis=(-2, -1)) / (2.0 * math.sqrt(2.0))
    return np.degrees(2.0 * np.arcsin(np.clip(d, 0.0, 1.0)))


@functools.cache
def _jitted_preintegrate():
    """``jax.jit(pidio_jax.preintegrate)`` (method static): one compile per window shape,
    reused by every (rate, horizon) with the same (B, n); unjitted, each call re-traces."""
    import jax

    import pidio_jax

    return jax.jit(pidio_jax.preintegrate, static_argnames=("method",))


def prediction_errors(win: dict, method: str) -> dict[str, np.ndarray]:
    """Errors of the state predicted from the true initial state over each window, in float64.

    One batched ``pidio_jax.preintegrate`` call (all windows), then ``pidio_jax.predict``.

    Args:
      win: :func:`gather_windows` output (B windows of n samples).
      method: "forster" or "accurate".

    Returns:
      {"rot": (B,) deg, "vel": (B,) m/s, "pos": (B,) m} error norms of the prediction.
    """
    import jax

    import pidio_jax

    with jax.enable_x64(True):
        pim = _jitted_preintegrate()(win["gyro"], win["acc"], win["dt"], method=method)
        # positions relative to the start (exact in float64; keeps km offsets out of the sum)
        init = pidio_jax.NavState(win["rot0"], win["vel0"], np.zeros_like(win["pos0"]))
        pred = pidio_jax.predict(init, pim, gravity=GRAVITY)
        rot, vel, pos = (np.asarray(x, np.float64) for x in pred)
    return {
        "rot": rotation_angle_deg(rot, win["rot1"]),
        "vel": np.linalg.norm(vel - win["vel1"], axis=-1),
        "pos": np.linalg.norm(pos - (win["pos1"] - win["pos0"]), axis=-1),
    }


def run_study(tracks: Sequence[Track], rates: Sequence[float], horizons: Sequence[float], *,
              sampling: str = "point", spacing_s: float = 0.1, max_starts: int | None = 2000,
              keep_errors: bool = False,
              progress: Callable[[str], None] | None = None) -> dict:
    """Median prediction errors of both methods for every (rate, horizon).

    Args:
      tracks: truth-rate signals (all with the same nominal ``rate_hz``).
      rates: IMU rates, Hz; those above the native rate are skipped (listed in ``skipped``).
      horizons: prediction horizons, s; each must be a whole number of samples at every rate.
      sampling: "point" or "average" (see :func:`subsample`).
      spacing_s, max_starts: the start grid (see :func:`start_points`).
      keep_errors: also return the per-start errors (``errors`` arrays (B,)) in each row.
      progress: called with one line per (rate, horizon) done.

    Returns:
      {"rows": [...], "skipped": [...], "num_starts": B, "native_rate_hz", ...}; each row has
      rate_hz, horizon_s, samples, theta_deg (median |omega| dt per sample, deg), and per
      quantity q in rot/vel/pos: ``median[method][q]``, ``p90[method][q]``, ``gain_pct[q]``
      (100 (Forster - accurate) / Forster of the medians).
    """
    native = {tr.rate_hz for tr in tracks}
    if len(native) != 1:
        raise ValueError(f"tracks have different native rates {sorted(native)}")
    native = native.pop()
    starts = start_points(tracks, max(horizons), spacing_s=spacing_s, max_starts=max_starts)
    rows, skipped, cache = [], [], {}
    for rate in rates:
        f = rate_factor(native, rate)
        if f is None:
            skipped.append({"rate_hz": rate, "reason": f"above the data's native rate "
                                                       f"{native:g} Hz"})
            continue
        for hz in horizons:
            n = hz * rate
            if abs(n - round(n)) > 1e-9 or round(n) < 1:
                raise UserError(f"horizon {hz} s is not a whole number of samples at {rate} Hz")
            n = int(round(n))
            t0 = time.perf_counter()
            win = gather_windows(tracks, starts, f, n, sampling, cache)
            theta = np.linalg.norm(win["gyro"], axis=-1) * win["dt"]
            row = {"rate_hz": float(rate), "horizon_s": float(hz), "samples": n,
                   "theta_deg": float(np.degrees(np.median(theta))),
                   "median": {}, "p90": {}, "gain_pct": {}}
            errs = {m: prediction_errors(win, m) for m in METHODS}
            for m in METHODS:
                row["median"][m] = {q: float(np.median(errs[m][q])) for q, _ in QUANTITIES}
                row["p90"][m] = {q: float(np.percentile(errs[m][q], 90)) for q, _ in QUANTITIES}
            for q, _ in QUANTITIES:
                fo, ac = row["median"]["forster"][q], row["median"]["accurate"][q]
                row["gain_pct"][q] = float(100.0 * (fo - ac) / fo) if fo > 0 else 0.0
            if keep_errors:
                row["errors"] = errs
            rows.append(row)
            if progress:
                progress(f"{rate:g} Hz, {hz:g} s ({n} samples x {len(starts)} starts): "
                         f"vel {row['median']['forster']['vel']:.3g} / "
                         f"{row['median']['accurate']['vel']:.3g} m/s "
                         f"(gain {row['gain_pct']['vel']:+.1f}%), "
                         f"{time.perf_counter() - t0:.1f} s")
    return {"rows": rows, "skipped": skipped, "num_starts": len(starts),
            "native_rate_hz": native, "sampling": sampling, "spacing_s": spacing_s,
            "sequences": [tr.name for tr in tracks],
            "duration_s": float(sum(tr.t[-1] - tr.t[0] for tr in tracks))}


# --------------------------------------------------------------------------------------------
# Reporting
# --------------------------------------------------------------------------------------------
def format_table(result: dict) -> str:
    """Markdown table: rows rate x horizon; per quantity Forster | accurate | gain columns."""
    head = "| rate (Hz) | horizon (s) | θ/sample (deg) |"
    rule = "|---:|---:|---:|"
    for q, unit in QUANTITIES:
        head += f" {q} Forster ({unit}) | {q} accurate ({unit}) | {q} gain |"
        rule += "---:|---:|---:|"
    lines = [head, rule]
    for r in result["rows"]:
        line = f"| {r['rate_hz']:g} | {r['horizon_s']:g} | {r['theta_deg']:.3g} |"
        for q, _ in QUANTITIES:
            line += (f" {r['median']['forster'][q]:.3g} | {r['median']['accurate'][q]:.3g} |"
                     f" {r['gain_pct'][q]:+.1f}% |")
        lines.append(line)
    return "\n".join(lines) + "\n"


def write_report(result: dict, out: str, title: str) -> dict[str, str]:
    """Writes results.md, results.json and errors_vs_rate.png into the folder ``out``."""
    os.makedirs(out, exist_ok=True)
    paths = {k: os.path.join(out, f) for k, f in
             (("md", "results.md"), ("json", "results.json"), ("png", "errors_vs_rate.png"))}
    notes = [f"Median over {result['num_starts']} start points ({result['spacing_s']:g} s grid) "
             f"of the test sequences ({', '.join(result['sequences'])}; "
             f"{result['duration_s']:.0f} s); native rate {result['native_rate_hz']:g} Hz, "
             f"{result['sampling']}-sampled; gain = (Forster - accurate) / Forster; "
             "θ/sample = median |ω| Δt."]
    notes += [f"Skipped {s['rate_hz']:g} Hz: {s['reason']}." for s in result["skipped"]]
    with open(paths["md"], "w") as f:
        f.write(f"## {title}\n\n{format_table(result)}\n" + "\n".join(notes) + "\n")
    serial = {k: v for k, v in result.items() if k != "rows"}
    serial["rows"] = [{k: v for k, v in r.items() if k != "errors"} for r in result["rows"]]
    serial["title"] = title
    with open(paths["json"], "w") as f:
        json.dump(serial, f, indent=1)
    plot(result, paths["png"], title)
    return paths


def plot(result: dict, path: str, title: str) -> None:
    """Median error vs rate (log-log), one panel per quantity, a line per horizon and method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result["rows"]
    horizons = sorted({r["horizon_s"] for r in rows})
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, (q, unit) in zip(axes, QUANTITIES, strict=True):
        for i, hz in enumerate(horizons):
            sel = sorted((r for r in rows if r["horizon_s"] == hz), key=lambda r: r["rate_hz"])
            x = [r["rate_hz"] for r in sel]
            for m, style in (("forster", "--"), ("accurate", "-")):
                ax.plot(x, [r["median"][m][q] for r in sel], style, marker="o", ms=3,
                        color=colors[i % len(colors)], label=f"{m}, {hz:g} s")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("IMU rate (Hz)")
        ax.set_ylabel(f"median {q} error ({unit})")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# --------------------------------------------------------------------------------------------
# Main
# --------------------------------------------------------------------------------------------
def _floats(text: str, what: str) -> list[float]:
    try:
        vals = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise UserError(f"--{what} must be comma-separated numbers; got {text!r}") from None
    if not vals or any(not v > 0 for v in vals):
        raise UserError(f"--{what} must be positive numbers; got {text!r}")
    return vals


def load_tracks(domain: str, data_cfg, size: str) -> tuple[list[Track], str]:
    """The test sequences' truth-rate tracks of a domain, and a one-line description."""
    if domain.startswith("synthetic_"):
        dom = domain.split("_", 1)[1]
        tracks = synthetic_tracks(dom, size, int(data_cfg.seed))
        return tracks, f"{domain} (size {size}, seed {data_cfg.seed}), 1 kHz noise-free truth"
    from pidio_jax.data import euroc, sources

    sources.check_root("euroc", data_cfg.root)
    seqs = euroc.load_euroc(data_cfg.root, list(data_cfg.splits.test))
    return ([sequence_track(s, 200.0) for s in seqs],
            "euroc, 200 Hz ADIS16448 with the ground-truth biases subtracted")


def _define_flags():
    from absl import flags

    from experiments import cli
    from pidio_jax.data import get_data_config

    flags.DEFINE_enum("domain", "synthetic_driving", list(DOMAINS), "Domain with truth.")
    flags.DEFINE_string("out", None, "Output folder (default runs/preintegration_study/<domain>, "
                        "<domain>_average with --sampling=average).")
    flags.DEFINE_string("size", "medium", "Synthetic size: full | medium | small | a float scale.")
    flags.DEFINE_string("rates", "200,100,50,20,10", "IMU rates, Hz (comma-separated).")
    flags.DEFINE_string("horizons", "0.1,1,2", "Horizons, s (comma-separated).")
    flags.DEFINE_enum("sampling", "point", ["point", "average"],
                      "Subsampling: point (zero-order hold of every f-th sample) or average.")
    flags.DEFINE_float("spacing", 0.1, "Start-point grid, s.")
    flags.DEFINE_integer("max_starts", 2000, "Cap on the start points (<= 0: no cap).")
    import ml_collections

    cli.define_config_dict(
        "config", ml_collections.ConfigDict({"data": get_data_config("synthetic_driving")}),
        "Data overrides: --config.data.root=/path (euroc), --config.data.seed=1.")


def main(argv):
    del argv
    from absl import flags

    from experiments import cli
    from pidio_jax.data import get_data_config

    FLAGS = flags.FLAGS
    domain = FLAGS.domain
    data_cfg = get_data_config(domain)
    for path, value in cli.present_overrides().items():
        if not path.startswith("data."):
            raise UserError(f"--config.{path}: only data fields apply to this study")
        keys = path.split(".")[1:]
        target = data_cfg
        for k in keys[:-1]:
            target = target[k]
        target[keys[-1]] = value
    size = FLAGS.size
    if "data.size" in cli.present_overrides():
        if FLAGS["size"].present and str(data_cfg.size) != size:
            raise UserError("--size and --config.data.size differ; give one")
        size = str(data_cfg.size)
    rates = _floats(FLAGS.rates, "rates")
    horizons = _floats(FLAGS.horizons, "horizons")
    default = domain if FLAGS.sampling == "point" else f"{domain}_{FLAGS.sampling}"
    out = FLAGS.out or os.path.join("runs", "preintegration_study", default)
    t0 = time.perf_counter()
    tracks, what = load_tracks(domain, data_cfg, size)
    print(f"{what}: {len(tracks)} test sequences, "
          f"{sum(tr.t[-1] - tr.t[0] for tr in tracks):.0f} s, loaded in "
          f"{time.perf_counter() - t0:.1f} s", flush=True)
    result = run_study(tracks, rates, horizons, sampling=FLAGS.sampling, spacing_s=FLAGS.spacing,
                       max_starts=FLAGS.max_starts if FLAGS.max_starts > 0 else None,
                       progress=lambda s: print("  " + s, flush=True))
    result["domain"] = domain
    result["source"] = what
    result["wall_s"] = time.perf_counter() - t0
    result["command"] = " ".join(["python -m experiments.preintegration_study", *sys.argv[1:]])
    title = (f"Forster vs accurate preintegration, {what}, {FLAGS.sampling}-sampled: "
             "median prediction error")
    paths = write_report(result, out, title)
    print()
    print(format_table(result))
    for s in result["skipped"]:
        print(f"note: skipped {s['rate_hz']:g} Hz ({s['reason']})")
    print(f"wrote {paths['md']}, {paths['json']}, {paths['png']} "
          f"({result['wall_s']:.0f} s in all)")


if __name__ == "__main__":
    from experiments import cli

    _define_flags()
    cli.run(main)
