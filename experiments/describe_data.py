"""Print the statistics of the synthetic motion domains and plot their dynamic-acceleration CDF.

Usage:
  python -m experiments.describe_data --domain=both --out=runs/dyn_acc_cdf.png [--size=full]

Domains: synthetic_driving, synthetic_handheld, or both. The generated domains are cached in
``--cache_dir`` (default: the data configs' cache, ``$PIDIO_CACHE`` or ``~/.cache/pidio_jax``).

"Dynamic acceleration" is the norm of the world-frame acceleration excluding gravity,
|| dv/dt || from the ground truth (see pidio_jax.data.dynamic_acceleration), as in the paper's
Fig. 2.
"""

from __future__ import annotations

import time

import numpy as np
from absl import flags

from experiments import cli

SYNTHETIC = ("synthetic_driving", "synthetic_handheld")
flags.DEFINE_enum("domain", "both", [*SYNTHETIC, "both"], "Domain(s) to describe.")
flags.DEFINE_string("out", "", "PNG path for the CDF plot (empty: no plot).")
flags.DEFINE_string("size", "full", "Size: full | medium | small | a float scale.")
flags.DEFINE_integer("seed", 0, "Generation seed.")
flags.DEFINE_string("cache_dir", None, "Cache folder for the generated domains ('' : none).")
FLAGS = flags.FLAGS
STATS = (("dyn_acc", "m/s^2"), ("gyro_norm", "rad/s"), ("yaw_rate", "rad/s"), ("speed", "m/s"))


def main(argv):
    del argv
    from pidio_jax import data

    domains = SYNTHETIC if FLAGS.domain == "both" else [FLAGS.domain]
    curves = {}
    for dom in domains:
        t0 = time.perf_counter()
        cache = FLAGS.cache_dir
        if cache is None:
            cache = data.get_data_config(dom).cache_dir
        seqs = data.generate_domain(dom.split("_", 1)[1], size=FLAGS.size, seed=FLAGS.seed,
                                    cache_dir=cache or None)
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
        fig.savefig(FLAGS.out, dpi=120)
        print(f"wrote {FLAGS.out}")


if __name__ == "__main__":
    cli.run(main, config_flag=None)
