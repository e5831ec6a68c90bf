"""Data parallelism: the same tiny run on 1 device (this process) and on 4 CPU devices in 2
processes of 2 devices each (``experiments.train --num_processes=2`` with
``--xla_force_host_platform_device_count=2``: gloo collectives over localhost, the batch
sharded over the devices of both processes; interrupted and resumed) gives the same loss curve
to float32 rounding and the same evaluation metrics. Its workdir, whose checkpoints' arrays are
laid out for 4 devices, evaluates on the one device of this process with the same metrics and
resumes training there."""

import json
import os
import socket
import subprocess
import sys

import numpy as np
import pytest
from helpers import handheld_config

from pidio_jax import checkpoint as ckpt
from pidio_jax import evaluation, training

#: The 2-process trainings (in subprocesses) are slow.
slow = pytest.mark.slow

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

def _curve(workdir):
    with open(os.path.join(workdir, "metrics.jsonl")) as f:
        records = [json.loads(line) for line in f]
    return records, np.array([r["loss"] for r in records if r["split"] == "train"])


# the flags that make experiments.train run handheld_config
CLI_FLAGS = [
    "--config=experiments/configs/synthetic_handheld.py:accurate,quick",
    "--config.data.size=small", "--config.model.hidden=16", "--config.model.fc_features=(16,)",
    "--config.batch_size=16", "--config.max_train_windows=64", "--config.max_val_windows=16",
    "--config.num_epochs=2", "--config.log_every_steps=2",
]


@pytest.fixture(scope="module")
def one_device(tmp_path_factory, data_cache):
    """The reference: handheld_config trained and evaluated on one device, in this process."""
    one = str(tmp_path_factory.mktemp("one"))
    training.train_and_evaluate(handheld_config(data_cache), one)
    return one, evaluation.evaluate(one)


def _assert_same_results(res_one, workdir):
    res = json.load(open(os.path.join(workdir, "results.json")))
    assert set(res["sequences"]) == set(res_one["sequences"])
    for name, values in res_one["sequences"].items():
        assert np.isfinite(values["disp_err"]), name
        for k, v in values.items():
            if not np.isfinite(v):  # RTE over 60 s of a sequence shorter than 60 s
                assert res["sequences"][name][k] is None, (name, k)
                continue
            np.testing.assert_allclose(res["sequences"][name][k], v, rtol=1e-3)


def _sequence_metrics(path):
    with open(path) as f:
        res = json.load(f)
    return {(name, k): v for name, values in res["sequences"].items() for k, v in values.items()}


def _assert_same_metrics(got, ref):
    """The same metrics to 1e-6 (the same checkpoint evaluated on other devices)."""
    assert got.keys() == ref.keys() and ref
    for key, v in ref.items():
        if v is None:  # RTE over a horizon longer than the sequence
            assert got[key] is None, key
        else:
            np.testing.assert_allclose(got[key], v, rtol=1e-6, err_msg=str(key))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _launch(workdir, cache, jax_cache, extra=()):
    """experiments.train on 2 local processes of 2 CPU devices each; their (rc, out, err)."""
    port = _free_port()
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "JAX_COMPILATION_CACHE_DIR": jax_cache,
           "XLA_FLAGS": f"{os.environ.get('XLA_FLAGS', '')} "
                        "--xla_force_host_platform_device_count=2"}
    cmd = [sys.executable, "-m", "experiments.train", *CLI_FLAGS,
           f"--config.data.cache_dir={cache}", f"--workdir={workdir}",
           f"--coordinator_address=localhost:{port}", "--num_processes=2", *extra]
    procs = [subprocess.Popen([*cmd, f"--process_id={i}"], cwd=ROOT, env=env, text=True,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE) for i in (0, 1)]
    try:
        outs = [p.communicate(timeout=600) for p in procs]
    finally:
        for p in procs:
            p.kill()
    return [(p.returncode, *o) for p, o in zip(procs, outs, strict=True)]


@slow
def test_two_processes_of_two_devices_agree_with_one_resume_and_restore_on_one(
        tmp_path, data_cache, jax_cache, one_device):
    one, res_one = one_device
    multi = str(tmp_path / "multi")
    # interrupted after 6 of 8 steps (the checkpoint of epoch 1 is at step 4), then resumed
    for extra in (["--config.stop_after_steps=6"], ["--evaluate"]):
        runs = _launch(multi, data_cache, jax_cache, extra)
        for i, (rc, _, err) in enumerate(runs):
            assert rc == 0, f"process {i}:\n{err[-3000:]}"
    (_, out0, err0), (_, out1, err1) = runs
    assert "average" in out0 and "average" not in out1  # process 0 reports, process 1 not
    for err in (err0, err1):  # both restored the checkpoint of epoch 1 (not a fresh start)
        assert "resumed from checkpoint step 4" in err, err[-2000:]
    rec_one, loss_one = _curve(one)
    rec_multi, loss_multi = _curve(multi)
    # one writer: each record once (two writers would duplicate them), the resume dropped the
    # records after the checkpoint it restored
    assert [(r["step"], r["split"]) for r in rec_multi] == [(r["step"], r["split"])
                                                           for r in rec_one]
    assert {r["num_devices"] for r in rec_one} == {1}
    assert {r["num_devices"] for r in rec_multi} == {4}
    assert {r["num_processes"] for r in rec_multi} == {2}
    assert len(loss_one) > 0
    # the batch mean is reduced in another order over 4 shards: float32 rounding only
    np.testing.assert_allclose(loss_multi, loss_one, rtol=1e-4)
    _assert_same_results(res_one, multi)

    # the 4-device workdir on the one device of this process: evaluated with the same metrics
    # and nothing taken for damage; training resumes from its checkpoint of epoch 2 (step 8)
    ref = _sequence_metrics(os.path.join(multi, "results.json"))  # evaluated on 4 devices
    os.remove(os.path.join(multi, "results.json"))
    evaluation.evaluate(multi)
    _assert_same_metrics(_sequence_metrics(os.path.join(multi, "results.json")), ref)
    assert not os.path.exists(os.path.join(multi, ckpt.DAMAGED_DIR))
    cfg = handheld_config(data_cache)
    cfg.num_epochs = 3
    out = training.train_and_evaluate(cfg, multi)
    assert [h["epoch"] for h in out["history"]] == [2] and out["step"] == 12
    assert not os.path.exists(os.path.join(multi, ckpt.DAMAGED_DIR))
    assert ckpt.checkpoint_steps(multi)[-1] == 12
    with open(os.path.join(multi, "metrics.jsonl")) as f:
        devices = [json.loads(line)["num_devices"] for line in f]
    assert devices[0] == 4 and devices[-1] == 1


def test_the_command_line_flags_make_the_in_process_reference_config(tmp_path):
    """The premise of the 2-process test: :data:`CLI_FLAGS` given to ``experiments.train``
    build the config of :func:`helpers.handheld_config` (the in-process reference), field for
    field, apart from the data cache folder (parsed by the command's own flags in a process
    that imports it and trains nothing)."""
    script = ("import sys\nfrom absl import flags\nimport experiments.train\n"
              "flags.FLAGS(sys.argv)\nprint(flags.FLAGS.config.to_json())")
    res = subprocess.run([sys.executable, "-c", script, *CLI_FLAGS, f"--workdir={tmp_path}"],
                         cwd=ROOT,
                         env=dict(os.environ, JAX_PLATFORMS="cpu"), capture_output=True,
                         text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    got, want = json.loads(res.stdout), json.loads(handheld_config(str(tmp_path)).to_json())
    got["data"].pop("cache_dir"), want["data"].pop("cache_dir")
    assert got == want
