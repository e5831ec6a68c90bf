"""Print the statistics of the synthetic motion domains, plot their dynamic-acceleration CDF and
their IMU spectra.

Usage:
  python -m experiments.describe_data --domain=both --out=runs/dyn_acc_cdf.png \
      --psd_out=runs/imu_psd.png [--size=full]
  python -m experiments.describe_data --config=experiments/configs/recordings.py \
      --config.data.root=DIR

With ``--config`` of a synthetic source whose ``data.randomize.enabled`` is True (e.g.
``experiments/configs/synthetic_general.py``) it prints each recording's draws (motion model
and scales, sensor noise, mounting angle and lever arm, gravity, clock offset and jitter;
:func:`pidio_jax.data.synthetic.draw_recording`) and writes them all to ``--draws_out`` (JSON,
the same list as the ``.draws.json`` beside the cache file), then the statistics below of the
config's data; ``--draws_only`` stops after the draws (nothing is generated).

With ``--config`` of the recordings source it lists each recording of ``data.root`` instead:
format, duration, IMU and truth rates, the bag topics used, the IMU samples dropped, the truth
dropouts bridged and the places it was split, its parts, and the split it is in
(:func:`pidio_jax.data.recordings.describe`). ``--workdir=DIR`` lists the recordings of the config a
workdir trained with (its ``config.json``, checked as ``experiments.evaluate`` checks it).

``--sampling=average`` describes the domains with averaged IMU samples (``data.sampling``); the
gyro sampling error (:func:`pidio_jax.data.diagnostics.gyro_sampling_error`) shows what the
sampling alone leaves in a 0.1 s PI feature's rotation, the velocity sampling error
(:func:`pidio_jax.data.diagnostics.velocity_sampling_error`) what sampling and each method's
discretisation leave in its velocity change.

Besides the motion statistics, each domain's spectral statistics (pidio_jax.data.spectra:
Welch PSD, 1024-sample segments, mean removed, summed over axes) are printed as min-max over
its test sequences next to the ranges measured on real data (KITTI's OXTS unit for driving,
OxIOD handheld) and the calibration target (band rms +-30 %, peak-to-median above
5 Hz <= 30, gait peaks +-0.15 Hz).

Domains: synthetic_driving, synthetic_handheld, or both. The generated domains are cached in
``--cache_dir`` (default: the data configs' cache, ``$PIDIO_CACHE`` or ``~/.cache/pidio_jax``).

"Dynamic acceleration" is the norm of the world-frame acceleration excluding gravity,
|| dv/dt || from the ground truth (see pidio_jax.data.dynamic_acceleration), as in the paper's
Fig. 2.
"""

from __future__ import annotations

import os
import time

import numpy as np
from absl import flags
from ml_collections import config_flags

from experiments import cli
from pidio_jax import fileio, registry
from pidio_jax.data import sources, spectra
from pidio_jax.errors import UserError

#: The synthetic sources of the registry whose domain is calibrated to a real dataset's
#: spectra (:data:`pidio_jax.data.spectra.REAL_RANGES`): synthetic_driving, synthetic_handheld.
SYNTHETIC = tuple(name for name, s in sources.REGISTRY.items()
                  if s.synthetic and s.domain in spectra.REAL_RANGES)
flags.DEFINE_enum("domain", "both", [*SYNTHETIC, "both"], "Domain(s) to describe.")
flags.DEFINE_string("out", "", "PNG path for the CDF plot (empty: no plot).")
flags.DEFINE_string("psd_out", "", "PNG path for the IMU PSD plot (empty: no plot).")
flags.DEFINE_string("size", "full", "Size: full | medium | small | a float scale.")
flags.DEFINE_integer("seed", 0, "Generation seed.")
flags.DEFINE_string("cache_dir", None, "Cache folder for the generated domains ('' : none).")
flags.DEFINE_enum("sampling", "point", ["point", "average"],
                  "Synthetic IMU samples (data.sampling): point or interval averages.")
config_flags.DEFINE_config_file("config", None, "A recordings config "
                                "(experiments/configs/recordings.py): list its recordings.")
flags.DEFINE_string("workdir", None, "A workdir trained on recordings: list the recordings of "
                    "its config.json.")
flags.DEFINE_string("draws_out", "", "With a randomized synthetic --config: JSON path of each "
                    "recording's draws (empty: not written).")
flags.DEFINE_bool("draws_only", False, "With a randomized synthetic --config: print the draws "
                  "and generate nothing.")
FLAGS = flags.FLAGS
STATS = (("dyn_acc", "m/s^2"), ("gyro_norm", "rad/s"), ("yaw_rate", "rad/s"), ("speed", "m/s"))


def describe_recordings(data_cfg) -> None:
    """Prints the table of :func:`pidio_jax.data.recordings.describe`."""
    from pidio_jax import evaluation_io
    from pidio_jax.data import recordings

    rows = recordings.describe(data_cfg)
    header = ["recording", "format", "duration (s)", "IMU (Hz)", "truth (Hz)", "topics",
              "dropped", "bridged", "split at", "parts", "split"]
    body = [[r["name"], r["format"], f"{r['duration_s']:.1f}", f"{r['imu_rate_hz']:.4g}",
             f"{r['truth_rate_hz']:.4g}", r["topics"], str(r["dropped"]), str(r["bridged"]),
             str(r["split_at"]), str(r["parts"]), r["split"]] for r in rows]
    print(f"== {data_cfg.root}: {len(rows)} recordings")
    print(evaluation_io.markdown_table(header, body))


def _g(x: float) -> str:
    return f"{x:.3g}"


def draws_rows(plan) -> list[dict]:
    """One row per recording of a randomized :class:`pidio_jax.data.synthetic.DomainPlan`: its
    name, split and draws (what ``--draws_out`` writes)."""
    return [{"name": name, "split": split, **d}
            for (name, _, split), d in zip(plan.layout, plan.draws, strict=True)]


def draws_table(plan) -> str:
    """The markdown table of a randomized plan's draws, one row per recording."""
    from pidio_jax import evaluation_io

    header = ["recording", "split", "motion", "speed x", "vibration x", "gyro ARW",
              "acc VRW", "gyro bias", "acc bias", "gyro bias rw", "acc bias rw", "mount (deg)",
              "lever (m)", "gravity", "offset (ms)", "jitter (ms)"]
    body = []
    for r in draws_rows(plan):
        n = r["noise"]
        body.append([r["name"], r["split"], r["motion"], _g(r["speed_scale"]),
                     _g(r["vibration_scale"]), _g(n["gyro_noise_density"]),
                     _g(n["acc_noise_density"]), _g(n["gyro_bias_sigma"]),
                     _g(n["acc_bias_sigma"]), _g(n["gyro_bias_rw"]), _g(n["acc_bias_rw"]),
                     f"{r['mount_angle_deg']:.1f}", f"{np.linalg.norm(r['lever_arm_m']):.3f}",
                     f"{r['gravity']:.4f}", f"{1e3 * r['time_offset_s']:.2f}",
                     f"{1e3 * r['jitter_std_s']:.3f}"])
    return evaluation_io.markdown_table(header, body)


def describe_draws(data_cfg) -> None:
    """Prints the draws of a randomized synthetic data block (units: ARW rad/s/sqrt(Hz), VRW
    m/s^2/sqrt(Hz), turn-on bias std rad/s and m/s^2, bias random walks rad/s^2/sqrt(Hz) and
    m/s^3/sqrt(Hz), gravity m/s^2) and writes them to ``--draws_out``."""
    from pidio_jax.data import synthetic

    plan = synthetic.domain_plan(
        sources.get(data_cfg.source).domain, size=data_cfg.size, seed=data_cfg.seed,
        noise=dict(data_cfg.noise), intrinsics=data_cfg.intrinsics,
        rate_hz=int(data_cfg.rate_hz), sampling=data_cfg.sampling,
        randomize=data_cfg.randomize)
    print(f"== {data_cfg.source} randomized (data.seed {data_cfg.seed}, size {data_cfg.size}, "
          f"{plan.rate_hz} Hz): the draws of its {len(plan.layout)} recordings")
    print(draws_table(plan))
    if FLAGS.draws_out:
        fileio.write_json(FLAGS.draws_out, draws_rows(plan))
        print(f"wrote {FLAGS.draws_out}")


def main(argv):
    del argv
    from pidio_jax import data

    config, what = FLAGS.config, "--config"
    if FLAGS.workdir is not None:
        from pidio_jax import workdir as wd

        config = wd.load_valid_config(FLAGS.workdir)
        what = os.path.join(FLAGS.workdir, wd.CONFIG_FILE)
    source = registry.find(config.data.source) if config is not None else None
    if config is not None and source is not None and source.synthetic:
        from pidio_jax import schema

        schema.validate(config)
        if config.data.get("randomize") is not None and config.data.randomize.enabled:
            describe_draws(config.data)
            if FLAGS.draws_only:
                return
        elif FLAGS.draws_only or FLAGS.draws_out:
            raise UserError(f"{what}: data.randomize.enabled is False; no draws to show")
        _describe_domains([config.data.source], config.data)
        return
    if config is not None:
        if config.data.source != "recordings":
            raise UserError(f"{what}: data source {config.data.source!r}; the list "
                            "of recordings is for the recordings source")
        if FLAGS.workdir is None:  # the config and its overrides, as train checks them
            from pidio_jax import schema

            data.resolve(config.data)
            schema.validate(config)
        describe_recordings(config.data)
        return

    _describe_domains(SYNTHETIC if FLAGS.domain == "both" else [FLAGS.domain])


def _describe_domains(domains, data_cfg=None) -> None:
    """Prints the statistics of the synthetic ``domains`` (source names) generated with the
    flags' size, seed and sampling, or, with ``data_cfg`` (a synthetic config's data block),
    with its size, seed, noise, rate, sampling and randomization; plots them as the flags
    say."""
    from pidio_jax import data
    from pidio_jax.data import diagnostics

    curves, psds = {}, {}
    for dom in domains:
        t0 = time.perf_counter()
        cache = FLAGS.cache_dir
        if cache is None:
            cache = (data_cfg or data.get_data_config(dom)).cache_dir
        if data_cfg is None:
            seqs = data.generate_domain(sources.get(dom).domain, size=FLAGS.size,
                                        seed=FLAGS.seed, sampling=FLAGS.sampling,
                                        cache_dir=cache or None)
        else:
            seqs = data.generate_domain(
                sources.get(dom).domain, size=data_cfg.size, seed=data_cfg.seed,
                noise=dict(data_cfg.noise), intrinsics=data_cfg.intrinsics,
                rate_hz=int(data_cfg.rate_hz), sampling=data_cfg.sampling,
                randomize=data_cfg.get("randomize"), cache_dir=cache or None)
        gen = time.perf_counter() - t0
        st = data.domain_statistics(seqs)
        splits = {s: sum(q.duration for q in seqs if q.meta.get("split") == s)
                  for s in ("train", "test")}
        print(f"== {dom}: {st['num_sequences']} sequences, {st['duration_s']:.0f} s "
              f"(train {splits['train']:.0f} s, test {splits['test']:.0f} s), "
              f"generated in {gen:.1f} s")
        for key, unit in STATS:
            if key in st:
                q = st[key]
                print(f"  {key:10s} [{unit:6s}] p10 {q['p10']:.3f}  p50 {q['p50']:.3f}  "
                      f"p90 {q['p90']:.3f}  p99 {q['p99']:.3f}  max {q['max']:.3f}")
        curves[dom] = np.sort(np.concatenate([data.dynamic_acceleration(s) for s in seqs]))
        test = [s for s in seqs if s.meta.get("split") == "test"]
        err = [diagnostics.gyro_sampling_error(s) for s in test]
        print(f"  gyro sampling error ({FLAGS.sampling} samples; noise-free gyro integrated over "
              f"0.1 s vs the truth, rms) {1e3 * min(err):.4g} - {1e3 * max(err):.4g} mrad over "
              f"the {len(test)} test sequences")
        for method in ("forster", "accurate"):
            err = [diagnostics.velocity_sampling_error(s, method=method) for s in test]
            print(f"  velocity sampling error ({method}; noise-free samples' dv over 0.1 s vs "
                  f"the truth's, rms) {1e3 * min(err):.4g} - {1e3 * max(err):.4g} mm/s")
        psds[dom] = [(s.name, *spectra.imu_psd(s)) for s in test]
        _print_spectra(sources.get(dom).domain, test, spectra)
    if FLAGS.out:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5, 3.5))
        for dom, x in curves.items():
            ax.plot(x, np.arange(1, x.size + 1) / x.size, label=dom)
        ax.axhline(0.9, color="gray", lw=0.6, ls="--")
        ax.set_xlabel("dynamic acceleration ||a - g|| [m/s$^2$]")
        ax.set_ylabel("cumulative fraction")
        ax.legend()
        ax.grid(alpha=0.3)
        fig.tight_layout()
        _save(fig, FLAGS.out)
        print(f"wrote {FLAGS.out}")
    if FLAGS.psd_out:
        _plot_psds(psds, FLAGS.psd_out)


def _print_spectra(domain, test, spectra):
    """Spectral statistics of the test sequences (min-max) next to the real ranges."""
    summ = spectra.summarize([spectra.imu_spectral_statistics(s) for s in test])
    print(f"  spectra of the {len(test)} test sequences (min - max) vs real "
          f"({'KITTI OXTS' if domain == 'driving' else 'OxIOD handheld'}):")
    for key, (real_lo, real_hi) in spectra.REAL_RANGES[domain].items():
        lo, hi = summ[key]
        t_lo, t_hi = spectra.target_range(domain, key)
        ok = "ok" if t_lo <= lo and hi <= t_hi else "OUT"
        real = f"{real_lo:.4g}" if real_lo == real_hi else f"{real_lo:.4g}-{real_hi:.4g}"
        target = f"<= {t_hi:.4g}" if t_lo == 0 else f"{t_lo:.4g}-{t_hi:.4g}"
        print(f"    {key:22s} {lo:9.4g} - {hi:<9.4g} real {real:13s} target {target:15s} {ok}")


def _plot_psds(psds, path):
    """Accelerometer and gyro PSDs (summed over axes) of each test sequence, one row a domain."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(psds), 2, figsize=(10, 3.2 * len(psds)), squeeze=False)
    for row, (dom, items) in zip(axes, psds.items(), strict=True):
        for name, f, pa, pg in items:
            row[0].loglog(f[1:], pa[1:], lw=0.7, label=name.split("/", 1)[-1])
            row[1].loglog(f[1:], pg[1:], lw=0.7)
        row[0].set_ylabel(f"{dom}\nacc PSD [(m/s$^2$)$^2$/Hz]")
        row[1].set_ylabel("gyro PSD [(rad/s)$^2$/Hz]")
        for ax in row:
            ax.grid(alpha=0.3, which="both")
            for edge in (0.5, 5.0, 10.0, 15.0):
                ax.axvline(edge, color="gray", lw=0.5, ls=":")
        row[0].legend(fontsize=6, ncol=2)
    for ax in axes[-1]:
        ax.set_xlabel("frequency [Hz]")
    fig.suptitle("Welch PSD of the test sequences (1024-sample segments, summed over axes)")
    fig.tight_layout()
    _save(fig, path)
    print(f"wrote {path}")


def _save(fig, path):
    """``fig.savefig(path, dpi=120)`` written atomically (never through a symbolic link at
    ``path``); the format follows the file's extension (png without one)."""
    fmt = os.path.splitext(path)[1][1:].lower() or "png"
    with fileio.atomic_open(path, "wb") as f:
        fig.savefig(f, dpi=120, format=fmt)


if __name__ == "__main__":
    cli.run(main, config_flag=None)
