"""The tables ``experiments.describe_data`` prints about data: a recordings folder's
recordings and a randomized synthetic domain's draws. A module without flags, so that tests and
other commands can call them in one process with any command's flags defined."""

from __future__ import annotations

import numpy as np


def describe_recordings(data_cfg) -> None:
    """Prints the table of :func:`pidio_jax.data.recordings.describe`."""
    from pidio_jax import evaluation_io
    from pidio_jax.data import recordings

    load_log = recordings.LoadLog()
    rows = recordings.describe(data_cfg, load_log)
    header = ["recording", "format", "duration (s)", "IMU (Hz)", "truth (Hz)", "topics",
              "units", "dropped", "out of order", "bridged", "split at", "parts", "split"]
    body = [[r["name"], r["format"], f"{r['duration_s']:.1f}", f"{r['imu_rate_hz']:.4g}",
             f"{r['truth_rate_hz']:.4g}", r["topics"], r["units"], str(r["dropped"]),
             str(r["out_of_order"]), str(r["bridged"]), str(r["split_at"]), str(r["parts"]),
             r["split"]] for r in rows]
    print(f"== {data_cfg.root}: {len(rows)} recordings")
    print(evaluation_io.markdown_table(header, body))
    for r in rows:
        if r["same_samples"] and r["name"] < r["same_samples"][0]:
            print(f"same IMU samples: {r['name']} and {', '.join(r['same_samples'])} (one "
                  "recording under several names; training refuses them: remove the copies)")
    for path, reason in load_log.skipped.items():
        print(f"skipped: {path}: {reason}")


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
