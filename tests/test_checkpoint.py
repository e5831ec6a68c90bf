"""The checkpoint format (``pidio_jax.checkpoint``): restore targets replicated over the current
devices and the classification of restore failures (a topology mismatch is not damage). A
workdir trained on 4 CPU devices (2 processes of 2) that evaluates and resumes on 1 is
tests/test_cli_parallel.py's, beside the multi-process run it reuses."""

import json
import os

import jax
import numpy as np
import orbax.checkpoint as ocp
import pytest

from pidio_jax import checkpoint as ckpt
from pidio_jax.errors import WorkdirError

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
