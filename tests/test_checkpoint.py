"""The checkpoint format (``pidio_jax.checkpoint``): restore targets replicated over the current
devices, the classification of restore failures (a topology mismatch is not damage), and a
workdir trained on 4 CPU devices that evaluates on 1 and on 2 and resumes on 1."""

import json
import os
import shutil
import subprocess
import sys
import textwrap

import jax
import numpy as np
import orbax.checkpoint as ocp
import pytest
from helpers import handheld_config

from pidio_jax import checkpoint as ckpt
from pidio_jax import training
from pidio_jax.errors import WorkdirError

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

#: The ValueError orbax raises when it restores without a target tree on other devices.
ORBAX_TOPOLOGY_ERROR = (
    "Topology mismatch detected. The checkpoint was saved with a different topology than the "
    "current one. Please provide a target tree with the desired topology to restore.")


def _fake_steps(workdir, steps, val_loss=1.0):
    """Checkpoint folders with a readable metrics file each (no arrays): enough for the
    step bookkeeping of :func:`ckpt.find_checkpoint` with a monkeypatched restore."""
    for s in steps:
        d = os.path.join(workdir, ckpt.CHECKPOINT_DIR, str(s), "metrics")
        os.makedirs(d)
        with open(os.path.join(d, "metrics"), "w") as f:
            json.dump({"val_loss": val_loss}, f)


# ------------------------------------------------------------------------------- unit tests


@pytest.mark.parametrize("text, expected", [
    (ORBAX_TOPOLOGY_ERROR, True),
    ("Sharding NamedSharding(...) refers to device 3, which this process does not have", True),
    ("Unable to open file default/_METADATA: unexpected end of JSON", False),
    ("parameter shapes differ from the model of config.json", False),
])
def test_topology_mismatch_is_told_from_damage(text, expected):
    assert ckpt.is_topology_mismatch(ValueError(text)) is expected


def test_topology_mismatch_raises_and_is_not_counted_as_damage(tmp_path, monkeypatch):
    workdir = str(tmp_path)
    _fake_steps(workdir, (4, 8))
    tried = []

    def restore(workdir, step, target=None, **kw):
        tried.append(step)
        raise ValueError(ORBAX_TOPOLOGY_ERROR)

    monkeypatch.setattr(ckpt, "restore_step", restore)
    with pytest.raises(WorkdirError, match=r"checkpoint step 8 .* does not fit the 1 devices of "
                   r"this run \(ValueError: Topology mismatch.*it is not damaged"):
        ckpt.find_checkpoint(workdir)
    assert tried == [8]  # no fallback to an older step: they were written on the same devices
    assert os.path.isdir(os.path.join(workdir, ckpt.CHECKPOINT_DIR, "8"))


def test_damaged_checkpoint_is_skipped_and_reported(tmp_path, monkeypatch):
    workdir = str(tmp_path)
    _fake_steps(workdir, (4, 8))

    def restore(workdir, step, target=None, **kw):
        if step == 8:
            raise ValueError("Unable to open file _METADATA")
        return {"step": step}

    monkeypatch.setattr(ckpt, "restore_step", restore)
    step, tree, bad = ckpt.find_checkpoint(workdir)
    assert (step, tree) == (4, {"step": 4})
    assert list(bad) == [8] and "_METADATA" in bad[8]
    ckpt.quarantine(workdir, bad)
    assert ckpt.checkpoint_steps(workdir) == [4]
    assert os.path.isdir(os.path.join(workdir, ckpt.DAMAGED_DIR, "8"))


def test_abstract_tree_replicates_jax_arrays_and_keeps_host_arrays():
    tree = {"w": jax.numpy.ones((3, 2)), "meta": {"step": np.asarray(5, np.int64)}}
    target = ckpt.abstract_tree(tree)
    assert target["w"].shape == (3, 2) and target["w"].dtype == np.float32
    assert target["w"].sharding.is_fully_replicated
    assert set(target["w"].sharding.device_set) == set(jax.devices())
    assert target["meta"]["step"].shape == () and target["meta"]["step"].dtype == np.int64
    assert not hasattr(target["meta"]["step"], "sharding") or target["meta"]["step"].sharding \
        is None


def test_restore_step_with_and_without_a_target(tmp_path):
    workdir = str(tmp_path)
    tree = {"w": jax.numpy.arange(6.0).reshape(3, 2), "n": np.arange(4, dtype=np.int64)}
    path = os.path.join(workdir, ckpt.CHECKPOINT_DIR, "3", "default")
    ckptr = ocp.StandardCheckpointer()
    ckptr.save(os.path.abspath(path), tree)
    ckptr.wait_until_finished()
    ckptr.close()
    for target in (None, ckpt.abstract_tree(tree)):
        out = ckpt.restore_step(workdir, 3, target)
        np.testing.assert_array_equal(np.asarray(out["w"]), np.arange(6.0).reshape(3, 2))
        np.testing.assert_array_equal(np.asarray(out["n"]), np.arange(4))
        assert out["w"].sharding.is_fully_replicated


# ------------------------------------------------------- a 4-device workdir on other counts

TRAIN_ON_4 = textwrap.dedent("""
    import shutil, sys, jax
    from pidio_jax import evaluation, training
    from tests.helpers import handheld_config
    assert jax.device_count() == 4, jax.devices()
    training.train_and_evaluate(handheld_config(sys.argv[2]), sys.argv[1])
    evaluation.evaluate(sys.argv[1])
    shutil.move(sys.argv[1] + "/results.json", sys.argv[1] + "/results.4.json")
""")


def _env(devices, jax_cache):
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "JAX_COMPILATION_CACHE_DIR": jax_cache}
    env.pop("XLA_FLAGS", None)
    if devices > 1:
        env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={devices}"
    return env


def _sequence_metrics(path):
    with open(path) as f:
        res = json.load(f)
    return {(name, k): v for name, values in res["sequences"].items() for k, v in values.items()}


@pytest.mark.slow
def test_four_device_workdir_evaluates_on_one_and_two_and_resumes_on_one(
        tmp_path, data_cache, jax_cache):
    workdir = str(tmp_path / "four")
    proc = subprocess.run([sys.executable, "-c", TRAIN_ON_4, workdir, data_cache], cwd=ROOT,
                          env=_env(4, jax_cache), capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    ref = _sequence_metrics(os.path.join(workdir, "results.4.json"))
    assert ref and all(np.isfinite(v) for (_, k), v in ref.items() if k == "disp_err")
    for devices in (1, 2):
        proc = subprocess.run([sys.executable, "-m", "experiments.evaluate",
                               f"--workdir={workdir}"], cwd=ROOT, env=_env(devices, jax_cache),
                              capture_output=True, text=True, timeout=900)
        assert proc.returncode == 0, f"{devices} device(s):\n{proc.stderr[-3000:]}"
        got = _sequence_metrics(os.path.join(workdir, "results.json"))
        assert got.keys() == ref.keys()
        for key, v in ref.items():
            if v is None:  # RTE over a horizon longer than the sequence
                assert got[key] is None, key
            else:
                np.testing.assert_allclose(got[key], v, rtol=1e-6, err_msg=f"{devices}: {key}")
        os.remove(os.path.join(workdir, "results.json"))
    assert not os.path.exists(os.path.join(workdir, ckpt.DAMAGED_DIR))

    # resumed on the one device of this process: the checkpoint of epoch 2 (step 8) restores
    cfg = handheld_config(data_cache)
    cfg.num_epochs = 3
    out = training.train_and_evaluate(cfg, workdir)
    assert [h["epoch"] for h in out["history"]] == [2] and out["step"] == 12
    assert not os.path.exists(os.path.join(workdir, ckpt.DAMAGED_DIR))
    assert ckpt.checkpoint_steps(workdir)[-1] == 12
    with open(os.path.join(workdir, "metrics.jsonl")) as f:
        devices = [json.loads(line)["num_devices"] for line in f]
    assert devices[0] == 4 and devices[-1] == 1
    shutil.rmtree(workdir)
