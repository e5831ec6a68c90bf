"""Randomized synthetic domains (``data.randomize``): per-recording draws of the sensor, the
mounting, gravity, timing and motion, reproducible from the seed, in the cache key, off by
default (the domains' own data unchanged)."""

import json
import os

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pidio_jax import schema
from pidio_jax.data import config, synthetic
from pidio_jax.errors import ConfigError

Z = (0.0, 0.0)
#: A randomization that draws no noise, no device errors and no timing error.
CLEAN = dict(enabled=True, gyro_noise_density=Z, acc_noise_density=Z, gyro_bias_sigma=Z,
             acc_bias_sigma=Z, gyro_bias_rw=Z, acc_bias_rw=Z, scale_error=0.0,
             misalignment_deg=0.0, time_offset_s=0.0, jitter_s=0.0)
MIX = ("driving", "handheld", "aggressive")


def _clean(**kw) -> synthetic.Randomize:
    return synthetic.Randomize(**{**CLEAN, **kw})


def _arrays(seq):
    return [seq.t, seq.gyro, seq.acc, seq.rot, seq.pos, seq.vel, *(
        seq.meta[a] for a in ("gyro_clean", "acc_clean", "gyro_bias", "acc_bias"))]


def _bitwise_equal(a, b) -> bool:
    return all(x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()
               for x, y in zip(_arrays(a), _arrays(b), strict=True))


@pytest.fixture
def short(monkeypatch):
    """Recordings of 3 s (the layout's minimum lowered), so that a domain generates fast."""
    monkeypatch.setattr(synthetic, "MIN_SEQUENCE_S", 3.0)
    return 1e-4  # the size: every recording at the minimum


def test_same_seed_same_data_bitwise_and_another_seed_differs():
    r = synthetic.Randomize(enabled=True, motions=MIX)
    seqs = [synthetic.simulate_sequence(
        "handheld", 3.0, seed=s, index=1,
        draws=synthetic.draw_recording(r, s, "handheld", 1, "driving")) for s in (7, 7, 8)]
    assert _bitwise_equal(seqs[0], seqs[1])
    assert seqs[0].meta["randomize"] == seqs[1].meta["randomize"]
    assert seqs[0].meta["randomize"] != seqs[2].meta["randomize"]
    assert not np.array_equal(seqs[0].acc, seqs[2].acc)


def test_domain_draws_per_recording_cached_and_written_beside(short, tmp_path):
    r = synthetic.Randomize(enabled=True, motions=MIX)
    first = synthetic.generate_domain("driving", size=short, seed=2, randomize=r,
                                      cache_dir=str(tmp_path))
    again = synthetic.generate_domain("driving", size=short, seed=2, randomize=r.as_dict(),
                                      cache_dir=str(tmp_path))  # from the cache file
    for a, b in zip(first, again, strict=True):
        assert _bitwise_equal(a, b)
        assert a.meta["randomize"] == b.meta["randomize"]
        assert b.meta["noise"] == a.meta["randomize"]["noise"] == a.meta["noise"]
        assert b.meta["intrinsics"] == a.meta["intrinsics"]
    draws = [s.meta["randomize"] for s in first]
    counts = sorted(sum(d["motion"] == m for d in draws) for m in MIX)
    assert counts == [3, 3, 4]  # 10 recordings of a 3-way mixture, balanced
    assert len({d["gravity"] for d in draws}) == len(draws)  # one draw per recording
    [npz] = [n for n in os.listdir(tmp_path) if n.endswith(".npz")]
    with open(synthetic.draws_path(str(tmp_path / npz)), encoding="utf-8") as f:
        written = json.load(f)
    assert [w["name"] for w in written] == [s.name for s in first]
    assert [w["split"] for w in written] == [s.meta["split"] for s in first]
    assert [{k: v for k, v in w.items() if k not in ("name", "split")} for w in written] == draws


def test_off_is_the_domains_own_data(short):
    """Randomize off (absent, a disabled Randomize, a config's default block) generates what
    the code path without randomization does, bitwise, and keeps its cache name."""
    block = config.get_data_config("synthetic_driving").randomize
    assert block.enabled is False
    plain = synthetic.generate_domain("driving", size=short, seed=4, cache_dir="")
    seqs = synthetic.generate_domain("driving", size=short, seed=4, randomize=block,
                                     cache_dir="")
    assert all(_bitwise_equal(a, b) for a, b in zip(plain, seqs, strict=True))
    assert all("randomize" not in s.meta for s in seqs)
    for off in (synthetic.Randomize(), block, dict(block), None):
        plan = synthetic.domain_plan("driving", size=short, seed=4, randomize=off)
        assert plan.draws is None and plan.randomize is None
        assert plan.name_key == synthetic.domain_plan("driving", size=short, seed=4).name_key
    one = synthetic.simulate_sequence("driving", 3.0, seed=4, index=2)
    assert _bitwise_equal(one, plain[2])


@pytest.mark.parametrize("field,value", [
    ("gravity", (9.7, 9.8)), ("lever_arm_m", (0.0, 0.5)), ("motions", ("driving",)),
    ("jitter_s", 0.001), ("gyro_noise_density", (1e-5, 1e-4)), ("mount_deg", (0.0, 90.0))])
def test_cache_key_covers_the_randomize_fields(field, value):
    base = synthetic.Randomize(enabled=True, motions=MIX)
    other = synthetic.Randomize(**{**base.as_dict(), field: value})
    keys = {synthetic.domain_plan("handheld", size="small", seed=0, randomize=r).name_key
            for r in (base, other, None)}
    assert len(keys) == 3
    # the draws are in the key: another seed, other draws, another key
    a = synthetic.domain_plan("handheld", size="small", seed=0, randomize=base)
    b = synthetic.domain_plan("handheld", size="small", seed=1, randomize=base)
    assert a.draws != b.draws and a.name_key != b.name_key


def test_lever_arm_mounting_and_gravity_against_the_truth():
    """The noise-free accelerometer of an IMU at lever arm r, rotated by R_BS, is the specific
    force of the point p + R r of the truth: its second differences, minus the drawn gravity,
    in the IMU frame (an independent reference: scipy rotations, finite differences)."""
    r = _clean(motions=("aggressive",), lever_arm_m=(1.0, 1.0), gravity=(9.7, 9.7))
    d = synthetic.draw_recording(r, 3, "handheld", 1)
    seq, traj = synthetic.simulate_sequence("handheld", 4.0, seed=3, index=1, draws=d,
                                            return_internal=True)
    h, rot, lever = traj.dt, traj.rot, np.array(d["lever_arm_m"])
    rbs = np.array(d["mount_rotation"])
    assert np.linalg.norm(lever) == pytest.approx(1.0) and d["gravity"] == 9.7
    p_imu = traj.pos + np.einsum("nij,j->ni", rot, lever)
    j = np.arange(len(seq.t)) * 10
    j = j[(j >= 2) & (j < len(p_imu) - 3)]
    acc = ((p_imu[j + 2] - p_imu[j + 1]) - (p_imu[j] - p_imu[j - 1])) / (2 * h * h)
    phi = Rotation.from_matrix(np.einsum("nji,njk->nik", rot[j], rot[j + 1])).as_rotvec()
    mid = rot[j] @ Rotation.from_rotvec(phi / 2).as_matrix()
    f_body = np.einsum("nji,nj->ni", mid, acc - np.array([0.0, 0.0, -9.7]))
    k = j // 10
    got = seq.meta["acc_clean"][k]
    np.testing.assert_allclose(got, f_body @ rbs, rtol=0, atol=0.01)
    np.testing.assert_allclose(seq.meta["gyro_clean"][k], (phi / h) @ rbs, rtol=0, atol=1e-9)
    # the lever terms are large here, so the comparison sees them
    assert np.sqrt(np.mean((traj.acc[j] @ rbs - got) ** 2)) > 1.0
    # no noise drawn: the measurement is the clean sample
    np.testing.assert_array_equal(seq.acc, seq.meta["acc_clean"])


def test_time_offset_and_jitter_move_the_sample_instants():
    r0 = _clean(motions=("handheld",), mount_deg=Z, lever_arm_m=Z, time_offset_s=0.004)
    d = synthetic.draw_recording(r0, 5, "handheld", 0)
    assert d["jitter_std_s"] == 0.0 and 0 < abs(d["time_offset_s"]) <= 0.004
    seq, traj = synthetic.simulate_sequence("handheld", 3.0, seed=5, index=0, draws=d,
                                            return_internal=True, rate_hz=50)
    want = np.empty((len(seq.t), 3))
    for k, t in enumerate(seq.t):  # linear interpolation between the 1 ms inputs
        x = min(max((t + d["time_offset_s"]) / traj.dt, 0.0), traj.gyro.shape[0] - 1.0)
        i = min(int(np.floor(x)), traj.gyro.shape[0] - 2)
        want[k] = traj.gyro[i] + (x - i) * (traj.gyro[i + 1] - traj.gyro[i])
    np.testing.assert_allclose(seq.meta["gyro_clean"], want, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(seq.t, np.arange(len(seq.t)) / 50.0)  # stamps nominal
    # jitter: each sample is taken at its own instant, (y - y0) / dy/dt estimates it
    d_j = {**d, "jitter_std_s": 3e-4}
    jit = synthetic.simulate_sequence("handheld", 3.0, seed=5, index=0, draws=d_j, rate_hz=50)
    rate = np.gradient(traj.gyro, traj.dt, axis=0)[np.arange(len(seq.t)) * 20 +
                                                   int(round(d["time_offset_s"] / traj.dt))]
    big = np.abs(rate) > 0.5 * np.abs(rate).max()
    dt_est = (jit.meta["gyro_clean"] - seq.meta["gyro_clean"])[big] / rate[big]
    assert np.std(dt_est) == pytest.approx(3e-4, rel=0.35)


def test_drawn_sensor_is_what_is_applied():
    """Measurement minus the drawn device error and the per-sequence bias is white noise of
    the drawn density (std density * sqrt(rate))."""
    r = synthetic.Randomize(enabled=True, motions=("driving",), lever_arm_m=Z)
    d = synthetic.draw_recording(r, 11, "driving", 3)
    seq = synthetic.simulate_sequence("driving", 3.0, seed=11, index=3, draws=d)
    assert seq.meta["noise"] == d["noise"] and seq.meta["randomize"] == d
    for s in ("gyro", "acc"):
        scale, mis = d["intrinsics"][f"{s}_scale"], d["intrinsics"][f"{s}_misalignment"]
        t = np.array([[(1 + scale[i]) * ((i == j) + mis[i][j]) for j in range(3)]
                      for i in range(3)])
        white = getattr(seq, s) - seq.meta[f"{s}_clean"] @ t.T - seq.meta[f"{s}_bias"]
        want = d["noise"][f"{s}_noise_density"] * np.sqrt(100.0)
        assert np.std(white) == pytest.approx(want, rel=0.12)  # 900 samples: 2.4 % std


def test_draws_stay_in_their_ranges_and_any_mounting_is_uniform():
    r = synthetic.Randomize(enabled=True, motions=MIX)
    motions = synthetic.mixture(r, 0, "handheld", ["train"] * 1000 + ["test"] * 500)
    draws = [synthetic.draw_recording(r, 0, "handheld", i, m) for i, m in enumerate(motions)]
    for k in ("gyro_noise_density", "acc_bias_rw"):
        lo, hi = getattr(r, k)
        x = np.log([d["noise"][k] for d in draws])
        assert np.log(lo) <= x.min() and x.max() <= np.log(hi)
        assert np.mean(x) == pytest.approx(0.5 * (np.log(lo) + np.log(hi)), abs=0.15)
    g = [d["gravity"] for d in draws]
    assert r.gravity[0] <= min(g) and max(g) <= r.gravity[1]
    lever = np.linalg.norm([d["lever_arm_m"] for d in draws], axis=1)
    assert lever.max() <= r.lever_arm_m[1] + 1e-12
    mats = np.array([d["mount_rotation"] for d in draws])
    np.testing.assert_allclose(mats @ np.swapaxes(mats, 1, 2), np.broadcast_to(np.eye(3),
                               mats.shape), atol=1e-12)
    angle = Rotation.from_matrix(mats).magnitude()
    np.testing.assert_allclose(np.rad2deg(angle), [d["mount_angle_deg"] for d in draws],
                               atol=1e-6)
    # a uniform rotation: E[R] = 0, E[angle] = pi / 2 + 2 / pi
    assert np.abs(mats.mean(axis=0)).max() < 0.06
    assert angle.mean() == pytest.approx(np.pi / 2 + 2 / np.pi, abs=0.04)
    for part, n in ((motions[:1000], 333), (motions[1000:], 166)):  # balanced in each split
        assert all(n <= part.count(m) <= n + 1 for m in MIX)
    assert motions[:30] != [MIX[i % 3] for i in range(30)]  # shuffled
    assert synthetic.mixture(r, 1, "handheld", ["train"] * 30) != motions[:30]
    small = synthetic.Randomize(enabled=True, mount_deg=(0.0, 30.0))
    a = [synthetic.draw_recording(small, 0, "handheld", i)["mount_angle_deg"]
         for i in range(200)]
    assert max(a) <= 30.0 + 1e-9 and max(a) > 25.0
    assert set(synthetic.mixture(small, 0, "handheld", ["train"] * 20)) == {"handheld"}


def test_schema_fields_validate_and_older_configs_read_off():
    from experiments.configs import synthetic_general, synthetic_handheld, synthetic_heldout

    c = synthetic_handheld.get_config("accurate")
    schema.validate(c)
    assert c.data.randomize.enabled is False
    d = json.loads(c.to_json())
    del d["data"]["randomize"]  # a config saved before the block
    up = schema.upgrade(d)
    assert up["data"]["randomize"]["enabled"] is False
    assert synthetic.Randomize.from_config(up["data"]["randomize"]) is None
    for mod in (synthetic_general, synthetic_heldout):
        g = mod.get_config("accurate")
        schema.validate(g)
        assert synthetic.Randomize.from_config(g.data.randomize).motions == MIX
    for path, bad in (("randomize.gravity", (9.9, 9.7)), ("randomize.motions", ("walking",)),
                      ("randomize.gyro_noise_density", (0.0, 1e-4)),
                      ("randomize.mount_deg", (0.0, 200.0)), ("randomize.jitter_s", -1.0)):
        g = synthetic_general.get_config("accurate")
        g.data.randomize[path.split(".")[1]] = bad
        with pytest.raises(ConfigError, match=f"data.{path}="):
            schema.validate(g)
    g = synthetic_general.get_config("accurate")
    g.data.intrinsics = "device"
    with pytest.raises(ConfigError, match="data.randomize.enabled=True.*intrinsics"):
        schema.validate(g)
    from experiments.configs import kitti

    assert "randomize" not in kitti.get_config("accurate").data


@pytest.mark.slow
def test_describe_data_prints_and_writes_the_draws(tmp_path):
    """``describe_data --config=<randomized> --draws_only``: one table row per recording and
    the JSON of its draws. Slow: a subprocess (the CLI's imports, ~6 s)."""
    import subprocess
    import sys

    from experiments.configs import synthetic_heldout

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = tmp_path / "draws.json"
    p = subprocess.run(
        [sys.executable, "-m", "experiments.describe_data",
         "--config=experiments/configs/synthetic_heldout.py", "--config.data.size=small",
         "--draws_only", f"--draws_out={out}"],
        cwd=root, capture_output=True, text=True, timeout=300,
        env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert p.returncode == 0, p.stderr[-2000:]
    d = synthetic_heldout.get_config("accurate").data
    plan = synthetic.domain_plan("handheld", size="small", seed=d.seed, rate_hz=d.rate_hz,
                                 randomize=d.randomize)
    rows = json.loads(out.read_text())
    assert [r["name"] for r in rows] == [n for n, _, _ in plan.layout]
    assert [{k: v for k, v in r.items() if k not in ("name", "split")} for r in rows] == plan.draws
    for (name, _, split), draw in zip(plan.layout, plan.draws, strict=True):
        line = [x for x in p.stdout.splitlines() if x.startswith(f"| {name} |")]
        assert len(line) == 1 and f"| {split} | {draw['motion']} |" in line[0]
        assert f"| {draw['gravity']:.4f} |" in line[0]
    assert "200 Hz" in p.stdout
