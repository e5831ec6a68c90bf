"""Writes into a workdir never follow a planted symbolic link, are atomic, and get the mode a
plain ``open(path, "w")`` would give (``pidio_jax.fileio`` and the writers that use it).

Each symlink test plants a link at an output's path that points to a "precious" file outside the
workdir and checks that the precious file is byte for byte untouched after the project wrote
its output (or refused to, with one line naming the link).
"""

from __future__ import annotations

import errno
import json
import os
import stat

import numpy as np
import pytest
from absl import logging as absl_logging

from pidio_jax import evaluation_io, fileio
from pidio_jax import workdir as wd
from pidio_jax.errors import WorkdirError

PRECIOUS = b"precious data, do not lose\n" * 3


@pytest.fixture
def precious(tmp_path):
    path = tmp_path / "outside" / "precious.txt"
    path.parent.mkdir()
    path.write_bytes(PRECIOUS)
    os.chmod(path, 0o640)
    return path


@pytest.fixture
def workdir(tmp_path):
    path = tmp_path / "wd"
    path.mkdir()
    return path


def _plant(link, target):
    link.parent.mkdir(parents=True, exist_ok=True)
    os.symlink(target, link)


def _untouched(precious):
    assert precious.read_bytes() == PRECIOUS
    assert stat.S_IMODE(os.stat(precious).st_mode) == 0o640


def _no_temp_files(folder):
    assert [n for n in os.listdir(folder) if n.startswith(fileio.TMP_PREFIX)] == []


@pytest.fixture
def umask():
    """Sets the process umask for one test (restored afterwards)."""
    old = os.umask(0o022)
    os.umask(old)
    yield lambda m: os.umask(m)
    os.umask(old)


def _mode(path):
    return stat.S_IMODE(os.lstat(path).st_mode)


# ------------------------------------------------------------------------------- the helpers


def test_atomic_write_replaces_a_symlink_instead_of_writing_through_it(workdir, precious):
    target = workdir / "results.json"
    _plant(target, precious)
    fileio.atomic_write_text(target, "new\n")
    _untouched(precious)
    assert not os.path.islink(target) and target.read_text() == "new\n"
    _no_temp_files(workdir)


@pytest.mark.parametrize("mask, expected", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_new_files_get_the_mode_of_a_plain_open(workdir, umask, mask, expected):
    umask(mask)
    plain = workdir / "plain.txt"
    with open(plain, "w") as f:  # the reference: what open() creates under this umask
        f.write("x")
    assert _mode(plain) == expected
    for name, write in (("a.txt", lambda p: fileio.atomic_write_text(p, "x")),
                        ("b.bin", lambda p: fileio.atomic_write_bytes(p, b"x")),
                        ("m.jsonl", lambda p: fileio.open_append(p).close())):
        write(workdir / name)
        assert _mode(workdir / name) == expected, name
    assert fileio.default_mode() == expected


def test_results_json_and_md_share_the_umask_mode(workdir, umask):
    umask(0o022)
    json_path, md_path = evaluation_io.write_results(
        str(workdir), {"sequences": {"a": {"ate": 1.0}}, "average": None})
    assert _mode(json_path) == _mode(md_path) == 0o644


def test_a_failure_mid_write_leaves_the_old_file(workdir):
    target = workdir / "drive_05_pred.txt"
    target.write_text("old contents\n")
    with pytest.raises(RuntimeError, match="boom"), fileio.atomic_open(target, "w") as f:
        f.write("half of the new")
        f.flush()
        raise RuntimeError("boom")
    assert target.read_text() == "old contents\n"
    _no_temp_files(workdir)


def test_disk_full_names_the_target_and_leaves_no_torn_file(workdir, monkeypatch):
    target = workdir / "trajectories" / "drive_05_pred.txt"
    target.parent.mkdir()
    target.write_text("old contents\n")

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(fileio.os, "fsync", full)
    with pytest.raises(OSError) as info:
        evaluation_io.write_kitti_poses(target, np.tile(np.eye(4), (3, 1, 1)))
    assert info.value.errno == errno.ENOSPC and info.value.filename == str(target)
    assert wd.is_disk_full(info.value)
    assert target.read_text() == "old contents\n"
    _no_temp_files(target.parent)


def test_a_denied_folder_names_the_target(workdir, monkeypatch):
    def denied(*args, **kwargs):
        raise PermissionError(errno.EACCES, "Permission denied", "/elsewhere/.tmp_x")

    monkeypatch.setattr(fileio.tempfile, "mkstemp", denied)
    with pytest.raises(PermissionError) as info:
        fileio.write_json(str(workdir / "config.json"), {"a": 1})
    assert info.value.filename == str(workdir / "config.json")


def test_append_refuses_a_symlink(workdir, precious):
    target = workdir / "metrics.jsonl"
    _plant(target, precious)
    with pytest.raises(WorkdirError, match=r"metrics\.jsonl is a symbolic link"):
        fileio.open_append(target)
    _untouched(precious)


def test_ensure_dir_refuses_a_symlinked_folder(workdir, precious):
    _plant(workdir / "trajectories", precious.parent)
    with pytest.raises(WorkdirError, match="trajectories is a symbolic link"):
        fileio.ensure_dir(workdir / "trajectories")
    assert os.listdir(precious.parent) == ["precious.txt"]


# ------------------------------------------------------------------ the project's writers


def test_trajectory_writers_replace_a_planted_symlink(workdir, precious):
    poses = np.tile(np.eye(4), (4, 1, 1))
    poses[:, 0, 3] = np.arange(4.0)
    kitti = workdir / "trajectories" / "drive_05_pred.txt"
    tum = workdir / "trajectories" / "drive_05_pred.tum"
    _plant(kitti, precious)
    _plant(tum, precious)
    evaluation_io.write_kitti_poses(kitti, poses)
    evaluation_io.write_tum(tum, np.arange(4.0) * 0.1, poses)
    _untouched(precious)
    assert not os.path.islink(kitti) and not os.path.islink(tum)
    np.testing.assert_array_equal(evaluation_io.read_kitti_poses(kitti), poses)
    expected = "".join(f"{0.1 * i:.9f} {float(i):.9e} {0.0:.9e} {0.0:.9e} {0.0:.9e} {0.0:.9e} "
                       f"{0.0:.9e} {1.0:.9e}\n" for i in range(4))
    assert tum.read_text() == expected


def test_results_and_json_writers_replace_a_planted_symlink(workdir, precious):
    for name in ("results.json", "results.md", "evaluation_meta.json"):
        _plant(workdir / name, precious)
    evaluation_io.write_results(str(workdir), {"sequences": {"a": {"ate": 2.0}}, "average": None})
    fileio.write_json(str(workdir / "evaluation_meta.json"), {"step": 3})
    _untouched(precious)
    assert json.loads((workdir / "results.json").read_text())["average"] == {"ate": 2.0}
    assert json.loads((workdir / "evaluation_meta.json").read_text()) == {"step": 3}


def test_plots_replace_a_planted_symlink_with_the_same_png(workdir, precious, tmp_path):
    fig = evaluation_io.new_figure((2, 2))
    fig.add_subplot().plot([0, 1], [1, 0])
    reference = tmp_path / "reference.png"
    fig.savefig(reference, format="png")  # what a direct savefig writes
    png = workdir / "plots" / "trajectory_a.png"
    _plant(png, precious)
    evaluation_io.save_figure(fig, png)
    _untouched(precious)
    assert png.read_bytes() == reference.read_bytes()


def test_metric_writer_refuses_a_symlinked_metrics_file(workdir, precious):
    _plant(workdir / wd.METRICS_FILE, precious)
    with pytest.raises(WorkdirError, match=r"metrics\.jsonl is a symbolic link"):
        wd.MetricWriter(str(workdir), 0)
    _untouched(precious)


def test_metric_rewrite_is_atomic_and_keeps_earlier_records(workdir):
    path = workdir / wd.METRICS_FILE
    path.write_text('{"step": 1, "split": "train"}\n{"step": 5, "split": "train"}\n{"st')
    writer = wd.MetricWriter(str(workdir), 2)
    writer.write(3, "train", {"loss": 0.5})
    writer.close()
    assert wd.read_metrics(str(path)) == [{"step": 1, "split": "train"},
                                          {"step": 3, "split": "train", "loss": 0.5}]
    _no_temp_files(workdir)


# ---------------------------------------------------------------------------------- the lock


def test_lock_refuses_a_symlink_and_leaves_its_target(workdir, precious):
    _plant(workdir / wd.LOCK_FILE, precious)
    with pytest.raises(WorkdirError) as info:
        wd.WorkdirLock(str(workdir)).acquire()
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(f"{workdir / wd.LOCK_FILE} is a symbolic link")
    assert "precious" not in msg
    _untouched(precious)


def test_lock_refuses_a_hard_link(workdir, precious):
    os.link(precious, workdir / wd.LOCK_FILE)
    with pytest.raises(WorkdirError, match="hard link"):
        wd.WorkdirLock(str(workdir)).acquire()
    _untouched(precious)


def test_stale_lock_message_shows_only_the_recorded_owner(workdir, monkeypatch):
    warnings = []
    monkeypatch.setattr(wd.logging, "warning", lambda fmt, *a: warnings.append(fmt % a))
    lock = workdir / wd.LOCK_FILE
    lock.write_bytes(b"precious data, do not lose\x1b[2J" * 10)
    with wd.WorkdirLock(str(workdir)):
        pass
    assert len(warnings) == 1 and "precious" not in warnings[0]
    assert warnings[0].endswith("(owner not recorded)")
    lock.write_text("pid 4242 on host-1 since 2026-01-02 03:04:05: python -m experiments.train "
                    "--workdir=x")
    warnings.clear()
    with wd.WorkdirLock(str(workdir)):
        pass
    assert warnings[0].endswith("(pid 4242 on host-1 since 2026-01-02 03:04:05: python -m "
                                "experiments.train --workdir=x)")
    assert not lock.exists()


def test_lock_writes_a_record_that_it_parses_back(workdir):
    with wd.WorkdirLock(str(workdir)):
        text = (workdir / wd.LOCK_FILE).read_text()
    owner = wd.lock_owner(text)
    assert owner is not None and owner.startswith(f"pid {os.getpid()} on ")


def test_read_only_workdir_lock_is_one_line(workdir, monkeypatch):
    real_open = os.open

    def read_only(path, flags, *args):
        if str(path).endswith(wd.LOCK_FILE):
            raise OSError(errno.EROFS, "Read-only file system", path)
        return real_open(path, flags, *args)

    monkeypatch.setattr(wd.os, "open", read_only)
    with pytest.raises(WorkdirError) as info:
        wd.WorkdirLock(str(workdir)).acquire()
    assert str(info.value) == (f"cannot lock {workdir}: cannot open {workdir / wd.LOCK_FILE} "
                               "(Read-only file system)")


def test_absl_logging_untouched():
    # the stale-lock test patches wd.logging.warning only for itself
    assert wd.logging.warning is absl_logging.warning
