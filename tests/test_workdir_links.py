"""What a workdir holds is never followed as a planted link (``checkpoints/``, its steps,
``tensorboard/``, ``damaged_checkpoints/``, ``config.json``, ``metrics.jsonl`` read before
anything else); evaluate, predict, export and init_from validate ``config.json`` with train's
schema; a best checkpoint whose files are damaged is named with the step used instead; the
data cache names itself when it cannot be written."""

import errno
import json
import os

import numpy as np
import pytest
from helpers import tiny_config, tiny_model_config, write_workdir

from experiments import cli
from pidio_jax import checkpoint as ckpt
from pidio_jax import evaluation
from pidio_jax import workdir as wd
from pidio_jax.data import _cache, kitti
from pidio_jax.errors import ConfigError, WorkdirError

PRECIOUS = b"precious\n"


@pytest.fixture
def outside(tmp_path):
    """A folder outside the workdir holding one precious step folder and file."""
    folder = tmp_path / "outside"
    (folder / "4").mkdir(parents=True)
    (folder / "4" / "keep.txt").write_bytes(PRECIOUS)
    return folder


def _listing(folder):
    return sorted(os.path.relpath(os.path.join(d, n), folder)
                  for d, dirs, files in os.walk(folder) for n in dirs + files)


def test_a_symlinked_checkpoints_folder_is_refused_for_writing_and_reading(tmp_path, outside):
    workdir = tmp_path / "wd"
    workdir.mkdir()
    os.symlink(outside, workdir / wd.CHECKPOINT_DIR)
    before = _listing(outside)
    for use in (ckpt.checkpoint_manager, ckpt.checkpoint_steps, ckpt.find_checkpoint):
        with pytest.raises(WorkdirError, match=r"checkpoints is a symbolic link \(to '.*outside'"
                           r"\); refusing"):
            use(str(workdir))
    assert _listing(outside) == before
    assert (outside / "4" / "keep.txt").read_bytes() == PRECIOUS


def test_a_symlinked_step_folder_is_refused(tmp_path, outside):
    workdir = tmp_path / "wd"
    (workdir / wd.CHECKPOINT_DIR).mkdir(parents=True)
    os.symlink(outside / "4", workdir / wd.CHECKPOINT_DIR / "4")
    with pytest.raises(WorkdirError, match=r"checkpoints/4 is a symbolic link"):
        ckpt.checkpoint_steps(str(workdir))
    with pytest.raises(WorkdirError, match=r"checkpoints/4 is a symbolic link"):
        ckpt.checkpoint_manager(str(workdir))
    assert (outside / "4" / "keep.txt").read_bytes() == PRECIOUS


def test_a_symlinked_tensorboard_folder_is_refused_before_anything_is_written(tmp_path,
                                                                              outside):
    workdir = tmp_path / "wd"
    workdir.mkdir()
    os.symlink(outside, workdir / "tensorboard")
    before = _listing(outside)
    with pytest.raises(WorkdirError, match=r"tensorboard is a symbolic link"):
        wd.MetricWriter(str(workdir), 0)
    assert _listing(outside) == before
    assert not os.path.exists(workdir / wd.METRICS_FILE)


def test_a_symlinked_damaged_checkpoints_folder_is_refused(tmp_path, outside):
    workdir = tmp_path / "wd"
    (workdir / wd.CHECKPOINT_DIR / "8").mkdir(parents=True)
    os.symlink(outside, workdir / wd.DAMAGED_DIR)
    before = _listing(outside)
    with pytest.raises(WorkdirError, match=r"damaged_checkpoints is a symbolic link"):
        ckpt.quarantine(str(workdir), {8: "damaged"})
    assert _listing(outside) == before
    assert os.path.isdir(workdir / wd.CHECKPOINT_DIR / "8")


def test_a_symlinked_metrics_file_is_refused_before_it_is_read(tmp_path, monkeypatch):
    target = tmp_path / "elsewhere.jsonl"
    target.write_text('{"step": 1}\n{"torn')  # a torn last line would be warned about
    workdir = tmp_path / "wd"
    workdir.mkdir()
    os.symlink(target, workdir / wd.METRICS_FILE)
    warned = []
    monkeypatch.setattr(wd.logging, "warning", lambda *a: warned.append(a))
    with pytest.raises(WorkdirError, match=r"metrics\.jsonl is a symbolic link"):
        wd.read_metrics(str(workdir / wd.METRICS_FILE))
    assert warned == []
    assert target.read_text() == '{"step": 1}\n{"torn'


def test_a_symlinked_config_is_refused(tmp_path):
    target = tmp_path / "other.json"
    target.write_text(json.dumps(wd.config_to_dict(tiny_config())))
    workdir = tmp_path / "wd"
    workdir.mkdir()
    os.symlink(target, workdir / wd.CONFIG_FILE)
    with pytest.raises(WorkdirError, match=r"config\.json is a symbolic link"):
        wd.load_config(str(workdir))


# ------------------------------------------------------------------ config.json validated


def _edited_workdir(tmp_path, edit) -> str:
    d = wd.config_to_dict(tiny_config())
    edit(d)
    workdir = tmp_path / "wd"
    workdir.mkdir()
    (workdir / wd.CONFIG_FILE).write_text(json.dumps(d))
    return str(workdir)


def _set(path, value):
    def edit(d):
        *parents, last = path.split(".")
        for p in parents:
            d = d[p]
        d[last] = value
    return edit


@pytest.mark.parametrize("path, value, rule", [
    ("model.hidden", -1, "must be an integer >= 1"),
    ("model.hidden", "sixteen", "must be an integer >= 1"),
    ("data.window", "40", "must be an integer >= 1"),
    ("data.chunk", 7, "must be a divisor of data.window"),
])
def test_an_edited_config_is_one_line_naming_file_field_and_rule(tmp_path, path, value, rule):
    workdir = _edited_workdir(tmp_path, _set(path, value))
    cfg_file = os.path.join(workdir, wd.CONFIG_FILE)
    expected = f"{cfg_file}: config field {path}={value!r}: {rule}"
    from pidio_jax.predictor import load_predictor

    for use in (lambda: ckpt.load_model(workdir),  # export and predict load this way
                lambda: load_predictor(workdir),
                lambda: evaluation.evaluate(workdir),
                lambda: ckpt.init_from(workdir, tiny_config(), None)):
        with pytest.raises(ConfigError) as e:
            use()
        assert str(e.value).startswith(expected)
        code, line = cli.failure(e.value)
        assert code == 2 and "\n" not in line and line.startswith(expected)


def test_an_unknown_kitti_sequence_names_data_splits():
    with pytest.raises(ConfigError, match=r"config field data\.splits: 'drive_00' is not a KITTI "
                       r"odometry sequence \(expected 00-10\)"):
        kitti.load_kitti_odometry_sequence("/etc", "drive_00")


# --------------------------------------------------------- a damaged best checkpoint warns


def test_a_best_checkpoint_with_every_file_truncated_is_named_with_the_step_used(tmp_path,
                                                                                 monkeypatch):
    workdir = str(tmp_path / "wd")
    write_workdir(workdir, tiny_model_config("raw"), [(4, 1.0), (8, 2.0)])  # 4 is the best
    assert ckpt.best_step(workdir) == 4
    for d, _, files in os.walk(os.path.join(workdir, wd.CHECKPOINT_DIR, "4")):
        for name in files:
            open(os.path.join(d, name), "w").close()  # truncated to 0 bytes
    warned = []
    monkeypatch.setattr(ckpt.logging, "warning", lambda msg, *a: warned.append(msg % a))
    _, info = ckpt.load_model(workdir, which="best")
    assert info["step"] == 8
    folder = os.path.join(workdir, wd.CHECKPOINT_DIR)
    warned = [w for w in warned if "checkpoint step" in w]  # ours, not Orbax's
    assert warned[0].startswith(f"checkpoint step 4 in {folder} cannot be restored (metrics "
                                "file ")
    assert warned[-1] == "using checkpoint step 8 instead"
    assert len(warned) == 2
    # every checkpoint damaged: one error naming them
    for d, _, files in os.walk(os.path.join(folder, "8")):
        for name in files:
            open(os.path.join(d, name), "w").close()
    with pytest.raises(WorkdirError, match=r"no checkpoint in .* restores: step 8: .*step 4:"):
        ckpt.load_model(workdir, which="best")


# -------------------------------------------------------------------------- the data cache


def test_a_cache_folder_that_is_a_file_is_one_line_naming_it(tmp_path):
    blocker = tmp_path / "cache"
    blocker.write_text("not a folder")
    path = str(blocker / "windows_x.npz")
    with pytest.raises(Exception) as e:
        _cache.save_npz_atomic(path, "k", {"a": np.zeros(3)})
    code, line = cli.failure(e.value)
    assert code == 2
    assert line.startswith(f"the data cache folder {blocker} cannot be created")
    assert "$PIDIO_CACHE" in line
    assert blocker.read_text() == "not a folder"


def test_a_full_disk_under_the_cache_names_the_cache_file_and_leaves_no_temp(tmp_path,
                                                                            monkeypatch):
    folder = tmp_path / "cache"
    path = str(folder / "windows_x.npz")

    def full(f, **arrays):
        f.write(b"PK partial")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(_cache.np, "savez", full)
    with pytest.raises(OSError) as e:
        _cache.save_npz_atomic(path, "k", {"a": np.zeros(3)})
    assert e.value.filename == path
    assert cli.failure(e.value) == (2, f"no space left on device (writing {path})")
    assert os.listdir(folder) == []


def test_a_run_whose_cache_disk_is_full_names_the_cache_not_the_workdir(tmp_path, monkeypatch):
    from pidio_jax import training

    cache = tmp_path / "cache"

    def full(f, **arrays):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(_cache.np, "savez", full)
    workdir = tmp_path / "wd"
    with pytest.raises(WorkdirError) as e:
        training.train_and_evaluate(tiny_config(cache_dir=str(cache)), str(workdir))
    line = str(e.value)
    assert line.startswith(f"no space left on device (writing {cache}/")
    assert line.endswith(".npz)") and str(workdir) not in line
    assert not workdir.exists()
    assert [n for n in os.listdir(cache) if n.startswith(".tmp_")] == []


def test_a_symlinked_step_metrics_file_is_damage_not_read(tmp_path):
    target = tmp_path / "metrics_elsewhere"
    target.write_text('{"val_loss": 0.5}')
    folder = tmp_path / "wd" / wd.CHECKPOINT_DIR / "4" / "metrics"
    folder.mkdir(parents=True)
    os.symlink(target, folder / "metrics")
    with pytest.raises(ValueError, match=r"metrics file .*/4/metrics/metrics: WorkdirError: .* "
                       "is a symbolic link"):
        ckpt.step_metrics(str(tmp_path / "wd"), 4)
    assert ckpt.best_step(str(tmp_path / "wd")) is None


def _contents(folder):
    """{relative path: bytes} of every file under ``folder`` (links not followed), with its
    folders as None."""
    out = {}
    for d, dirs, files in os.walk(folder):
        for n in dirs:
            out[os.path.relpath(os.path.join(d, n), folder)] = None
        for n in files:
            with open(os.path.join(d, n), "rb") as f:
                out[os.path.relpath(os.path.join(d, n), folder)] = f.read()
    return out


def _fresh_run_files(folder):
    """What a run writes before its first checkpoint, each file with its own bytes."""
    folder.mkdir(parents=True)
    (folder / wd.CONFIG_FILE).write_bytes(b'{"seed": 7}\n')
    (folder / wd.METRICS_FILE).write_bytes(b"")
    (folder / wd.TENSORBOARD_DIR).mkdir()
    (folder / wd.TENSORBOARD_DIR / "events.out.tfevents.1").write_bytes(PRECIOUS)
    (folder / wd.CHECKPOINT_DIR).mkdir()


def test_a_linked_fresh_workdir_is_not_removed_and_its_target_is_untouched(tmp_path):
    """A workdir that is a link to a folder holding only a fresh run's files: the link is kept
    and the target's files (its config.json too) are byte-identical after."""
    target = tmp_path / "target"
    _fresh_run_files(target)
    before = _contents(target)
    link = tmp_path / "wd"
    link.symlink_to(target, target_is_directory=True)
    assert not wd.remove_fresh_workdir(str(link))
    assert link.is_symlink() and os.readlink(link) == str(target)
    assert _contents(target) == before and before[wd.CONFIG_FILE] == b'{"seed": 7}\n'


def test_links_inside_a_fresh_workdir_are_removed_as_links(tmp_path):
    """A fresh workdir whose config.json and tensorboard/ are links out of it is removed; the
    links' targets are byte-identical after."""
    outside = tmp_path / "outside"
    _fresh_run_files(outside)
    before = _contents(outside)
    work = tmp_path / "wd"
    work.mkdir()
    (work / wd.CONFIG_FILE).symlink_to(outside / wd.CONFIG_FILE)
    (work / wd.TENSORBOARD_DIR).symlink_to(outside / wd.TENSORBOARD_DIR,
                                           target_is_directory=True)
    assert wd.remove_fresh_workdir(str(work)) and not os.path.lexists(work)
    assert _contents(outside) == before
