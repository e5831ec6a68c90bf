"""Failures a user causes end with one ``error: ...`` line (``experiments/cli.py`` ``run``).

In-process: :func:`experiments.cli.failure` sorts exceptions into user errors (with their exit
status and message) and bugs; simulated ``OSError``s stand in for a read-only or denied workdir
or cache (the tests run as root, which ignores file permissions), and a ``JaxRuntimeError``
with XLA's ``RESOURCE_EXHAUSTED`` text for out of device memory.
:func:`pidio_jax.workdir.remove_fresh_workdir` keeps anything that holds a checkpoint, a user's
file or a held lock. On a copy of the shared trained workdir, under a set ``$PIDIO_CACHE``:
evaluating caches data where ``$PIDIO_CACHE`` says, never where an edited ``config.json`` says,
and a workdir resumed under another ``$PIDIO_CACHE`` (a moved workdir) is not a config mismatch.

In a subprocess (``python -m experiments.train``, a tiny config): Ctrl-C during a training exits
130 with the resume command and leaves no empty workdir.
"""

from __future__ import annotations

import errno
import fcntl
import json
import logging
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import pytest
from helpers import TINY_FLAGS, tiny_config
from trained import copy_workdir

from experiments import cli
from experiments.configs import synthetic_driving
from pidio_jax import evaluation, training
from pidio_jax.workdir import remove_fresh_workdir

REPO = Path(__file__).resolve().parents[1]
TIMEOUT = 300
TINY = TINY_FLAGS


# ------------------------------------------------------------------------------ in-process


@pytest.mark.parametrize("err, text", [
    (OSError(errno.EROFS, "Read-only file system", "/ro/wd/.lock"),
     "read-only file system: /ro/wd/.lock"),
    (PermissionError(errno.EACCES, "Permission denied", "/home/u/runs/wd"),
     "permission denied: /home/u/runs/wd"),
    (PermissionError(errno.EACCES, "Permission denied", "/cache/.tmp_abc.npz"),
     "permission denied: /cache/.tmp_abc.npz"),
])
def test_denied_or_read_only_files_are_one_line_naming_the_file(err, text):
    code, message = cli.failure(err)
    assert code == 2 and message.startswith(text) and "\n" not in message


def test_an_os_error_inside_another_exception_is_found():
    try:
        try:
            raise OSError(errno.EROFS, "Read-only file system", "/ro/wd/checkpoints/4")
        except OSError as inner:
            raise RuntimeError("checkpoint save failed") from inner
    except RuntimeError as outer:
        code, message = cli.failure(outer)
    assert code == 2 and message.startswith("read-only file system: /ro/wd/checkpoints/4")


def test_disk_full_names_the_file():
    err = OSError(errno.ENOSPC, "No space left on device", "/wd/trajectories/drive_05_pred.txt")
    assert cli.failure(err) == (
        2, "no space left on device (writing /wd/trajectories/drive_05_pred.txt)")


def _resource_exhausted():
    return jax.errors.JaxRuntimeError(
        "RESOURCE_EXHAUSTED: Out of memory while trying to allocate 68719476736 bytes.\n"
        "BufferAssignment OOM Debugging.\n...")


def test_out_of_device_memory_names_the_batch_size_and_a_smaller_one(monkeypatch):
    monkeypatch.setattr(cli, "_batch_size", lambda flag: 512)
    code, message = cli.failure(_resource_exhausted())
    assert code == 2 and "\n" not in message
    assert message.startswith("out of device memory with batch_size=512; lower it, e.g. "
                              "--config.batch_size=256 (RESOURCE_EXHAUSTED: Out of memory")


def test_out_of_device_memory_without_a_config_flag():
    code, message = cli.failure(_resource_exhausted(), config_flag=None)
    assert code == 2 and message.startswith("out of device memory; lower the batch size")


def test_interrupt_names_the_resume_command(monkeypatch):
    monkeypatch.setattr(sys, "argv", ["/x/experiments/train.py", "--workdir=runs/a b"])
    code, message = cli.failure(KeyboardInterrupt())
    assert code == 130
    assert message.startswith("interrupted; rerun the same command to resume: ")
    assert message.endswith("'--workdir=runs/a b'")


@pytest.mark.parametrize("err", [ValueError("a bug"), KeyError("x"),
                                 OSError(errno.ENOENT, "No such file", "/x"), SystemExit(3)])
def test_bugs_keep_their_traceback(err):
    assert cli.failure(err) is None


def _fresh(tmp_path, *names):
    wd = tmp_path / "wd"
    wd.mkdir()
    for n in names:
        p = wd / n
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text("x")
    return wd


def test_a_fresh_workdir_without_checkpoints_is_removed(tmp_path):
    wd = _fresh(tmp_path, "config.json", "metrics.jsonl", "tensorboard/events.out")
    (wd / "checkpoints").mkdir()
    assert remove_fresh_workdir(str(wd)) and not wd.exists()


@pytest.mark.parametrize("names", [("config.json", "checkpoints/4/x"), ("config.json", "notes")])
def test_a_workdir_with_a_checkpoint_or_a_users_file_is_kept(tmp_path, names):
    wd = _fresh(tmp_path, *names)
    assert not remove_fresh_workdir(str(wd))
    assert sorted(p.relative_to(wd).as_posix() for p in wd.rglob("*") if p.is_file()) == \
        sorted(names)


def test_a_workdir_whose_lock_is_held_is_kept(tmp_path):
    wd = _fresh(tmp_path, "config.json", ".lock")
    with open(wd / ".lock") as f:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX)  # another run holds it (flock: per open file)
        assert not remove_fresh_workdir(str(wd))
    assert (wd / "config.json").exists()


@pytest.mark.slow
def test_evaluate_caches_where_the_environment_says_and_a_moved_workdir_resumes(
        tmp_path, data_cache, trained_accurate, monkeypatch, caplog):
    """What ``experiments.evaluate`` and ``experiments.train`` call, in-process under a set
    ``$PIDIO_CACHE`` (read from ``os.environ`` at each call): evaluating a workdir whose
    ``config.json`` names another cache writes nothing there and caches where the environment
    says; a config made under another ``$PIDIO_CACHE`` (the workdir moved to another machine)
    resumes the run (4 more steps) with no config mismatch and no "config changed", fills the
    new cache and records it in ``config.json``."""
    workdir = Path(copy_workdir(trained_accurate[0], tmp_path / "wd"))
    config_path = workdir / "config.json"
    config = json.loads(config_path.read_text())
    assert config["data"]["cache_dir"] == data_cache
    evil = tmp_path / "deep" / "evil"
    config["data"]["cache_dir"] = str(evil)
    config_path.write_text(json.dumps(config))
    (workdir / "results.json").unlink(missing_ok=True)

    monkeypatch.setenv("PIDIO_CACHE", data_cache)
    evaluation.evaluate(str(workdir))
    assert not (tmp_path / "deep").exists()
    assert (workdir / "results.json").is_file()

    # the same workdir on "another machine": another cache; resuming is not a config change
    moved = tmp_path / "other_cache"
    monkeypatch.setenv("PIDIO_CACHE", str(moved))
    env_default = synthetic_driving.get_config("accurate,quick").data.cache_dir
    assert env_default == str(moved)  # a config's default cache is the environment's
    config = tiny_config(cache_dir=env_default)
    config.num_epochs += 1
    with caplog.at_level(logging.INFO):
        out = training.train_and_evaluate(config, str(workdir))
    assert out["step"] == 12  # resumed from step 8, not started afresh
    assert caplog.records and "config changed" not in caplog.text
    assert not list(workdir.glob("config.*.json"))
    assert not (tmp_path / "deep").exists() and any(moved.iterdir())
    assert json.loads(config_path.read_text())["data"]["cache_dir"] == str(moved)


# ---------------------------------------------------------------------------- subprocesses


def _env(cache: Path, jax_cache: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("KITTI_RAW_ROOT", "OXIOD_ROOT")}
    env.update(PIDIO_CACHE=str(cache), JAX_COMPILATION_CACHE_DIR=jax_cache,
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
    return env


def _last_error_line(stderr: str) -> str:
    assert "Traceback" not in stderr, stderr[-3000:]
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert lines and lines[-1].startswith("error: "), stderr[-3000:]
    assert sum(ln.startswith("error:") for ln in lines) == 1, stderr[-3000:]
    return lines[-1]


def _sigint_as_in_a_terminal():
    """In the child before exec: SIGINT delivered and handled by default. A child inherits an
    ignored SIGINT from a background job (Python then installs no KeyboardInterrupt handler)
    and a blocked one from a thread that masks it (pytest-xdist's workers)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


@pytest.mark.slow
def test_ctrl_c_is_one_line_with_the_resume_command_and_no_empty_workdir(
        tmp_path, data_cache, jax_cache):
    workdir = tmp_path / "interrupted"
    argv = ("experiments.train", *TINY, "--config.num_epochs=500", f"--workdir={workdir}")
    with open(tmp_path / "int.err", "w") as err:
        proc = subprocess.Popen([sys.executable, "-m", *argv], cwd=REPO,
                                env=_env(Path(data_cache), jax_cache), stderr=err,
                                stdout=subprocess.DEVNULL, stdin=subprocess.DEVNULL,
                                preexec_fn=_sigint_as_in_a_terminal)
    try:
        deadline = time.monotonic() + TIMEOUT
        while not workdir.exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert proc.poll() is None, (tmp_path / "int.err").read_text()
        # Ctrl-C, pressed again while the run goes on: a KeyboardInterrupt raised while a
        # garbage-collection callback runs (JAX registers one) is dropped by Python
        # ("Exception ignored in ..."), as a user would see, so one press can be lost
        rc = None
        for _ in range(int(TIMEOUT / 2)):
            if "error: interrupted" not in (tmp_path / "int.err").read_text(errors="replace"):
                proc.send_signal(signal.SIGINT)  # our own child, by its pid
            try:
                rc = proc.wait(timeout=2)
                break
            except subprocess.TimeoutExpired:
                continue
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err_text = (tmp_path / "int.err").read_text(errors="replace")
    # Python's own report of a press dropped inside JAX's garbage-collection callback (a known
    # limitation: that press is lost, the next one stops the run), not a traceback of ours
    err_text = re.sub(r"Exception ignored in: <function _xla_gc_callback[^\n]*\n"
                      r"Traceback \(most recent call last\):\n(?:  [^\n]*\n)*"
                      r"KeyboardInterrupt: ?\n",
                      "", err_text)
    line = _last_error_line(err_text)
    assert rc == 130
    assert line == ("error: interrupted; rerun the same command to resume: python -m "
                    f"experiments.train {' '.join(TINY[:4])} '{TINY[4]}' {' '.join(TINY[5:])} "
                    f"--config.num_epochs=500 --workdir={workdir}")
    ckpts = workdir / "checkpoints"
    # interrupted before its first checkpoint: nothing to resume, no workdir left behind
    assert not workdir.exists() or (ckpts.is_dir() and any(n.isdigit()
                                                           for n in os.listdir(ckpts)))
