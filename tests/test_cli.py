"""The experiments' mains as a user runs them (``python -m experiments.X`` in subprocesses).

Pins the contract of ``experiments/cli.py``: a user error prints one ``error: ...`` line and
exits 2 without touching the workdir; a diverging run exits 1 with one line; ``--help`` exits 0
and lists the config choices; one run at a time holds a workdir, and a run killed with SIGKILL
is resumed by the next one to bitwise the parameters of an uninterrupted run; normal runs print
no backend-probing or Orbax INFO noise.

Each command is a process of its own (its own exit status and stderr). The user-error and
``--help`` commands, and the divergence (given a split tuple), reproduce and evaluate commands,
are forked from one interpreter that imported the libraries once (:func:`helpers.run_mains`:
each pays for its main and its work, not for importing JAX); the reference training and the
lock test's runs, which the test stops, freezes and kills, are plain ``python -m``
subprocesses. Independent runs go on concurrently (the quick commands beside the reference
training; the divergence, reproduce and evaluate commands during the lock test), on a tiny
config (window 40, 64 windows, hidden 16), with one data cache and one JAX compilation cache
shared by the module's runs. The config-field errors' lines are also checked in-process (the
module's fast test).
"""

from __future__ import annotations

import collections
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import TINY_FLAGS, run_mains

from experiments import cli
from pidio_jax import checkpoint as ckpt
from pidio_jax import schema
from pidio_jax.errors import ConfigError

REPO = Path(__file__).resolve().parents[1]
TIMEOUT = 600  # seconds per subprocess (runs take ~5-20 s on 2 idle cores)
EPOCHS = 6  # of the reference / lock test runs: 4 steps each, so 24 steps in all
STEPS_PER_EPOCH = 4

MODES = ("raw", "forster", "accurate")
VARIANTS = ("quick", "main", "paper")
DOMAINS = ("synthetic_driving", "synthetic_handheld", "kitti", "oxiod", "euroc")

TINY = (*TINY_FLAGS, "--config.log_every_steps=2")
#: A learning rate that makes the tiny run diverge in its 2nd epoch (after one checkpoint).
DIVERGING = ("--config.num_epochs=10", "--config.optim.lr=1e3", "--config.optim.warmup_steps=40")
#: The absl log line prefix, e.g. ``I1214 22:14:23.108635 1399 training.py:324] ...``.
LOG_LINE = re.compile(r"^([IWEF])\d{4} \S+\s+\d+ ([^:\s]+):\d+\]")


# --------------------------------------------------------------------------------- helpers


class Result:
    def __init__(self, name, argv, rc, stdout, stderr, seconds, cpu):
        self.name, self.argv, self.rc = name, argv, rc
        self.stdout, self.stderr, self.seconds, self.cpu = stdout, stderr, seconds, cpu

    def __repr__(self) -> str:
        return (f"<{self.name}: rc {self.rc} after {self.seconds:.1f}s ({self.cpu:.1f}s CPU); "
                f"argv {self.argv}; "
                f"stderr tail:\n{self.stderr[-3000:]}\nstdout tail:\n{self.stdout[-1000:]}>")


class Proc:
    """One ``python -m <argv>`` subprocess (cwd: the repo root), output into files."""

    def __init__(self, name: str, argv: tuple, env: dict, folder: Path):
        self.name, self.argv = name, argv
        self.out_path, self.err_path = folder / f"{name}.out", folder / f"{name}.err"
        self.t0 = time.monotonic()
        with open(self.out_path, "w") as out, open(self.err_path, "w") as err:
            self.popen = subprocess.Popen([sys.executable, "-m", *argv], cwd=REPO, env=env,
                                          stdout=out, stderr=err, stdin=subprocess.DEVNULL)
        self.result: Result | None = None

    @property
    def pid(self) -> int:
        return self.popen.pid

    def stderr(self) -> str:
        return self.err_path.read_text(errors="replace")

    def _reap(self, deadline: float) -> tuple[int, float]:
        """(exit code, CPU seconds) of the process, waited for until ``deadline``."""
        while True:
            if self.popen.returncode is not None:  # already reaped by Popen.poll()
                return self.popen.returncode, float("nan")
            pid, status, usage = os.wait4(self.pid, os.WNOHANG)
            if pid:
                self.popen.returncode = os.waitstatus_to_exitcode(status)
                return self.popen.returncode, usage.ru_utime + usage.ru_stime
            if time.monotonic() > deadline:
                self.popen.kill()
                self.popen.wait()
                pytest.fail(f"{self.name} ran past {TIMEOUT}s; stderr:\n{self.stderr()[-3000:]}")
            time.sleep(0.02)

    def wait(self, timeout: float = TIMEOUT) -> Result:
        if self.result is None:
            rc, cpu = self._reap(self.t0 + timeout)
            self.result = Result(self.name, self.argv, rc,
                                 self.out_path.read_text(errors="replace"), self.stderr(),
                                 time.monotonic() - self.t0, cpu)
        return self.result


class Runs:
    """The module's subprocesses by name: ``start`` is idempotent, ``wait`` gives the result."""

    def __init__(self, base: Path, env: dict):
        self.base, self.env, self.procs = base, env, {}
        (base / "logs").mkdir()

    def start(self, name: str, *argv: str, env: dict | None = None) -> Proc:
        if name not in self.procs:
            self.procs[name] = Proc(name, argv, env or self.env, self.base / "logs")
        return self.procs[name]

    def wait(self, name: str) -> Result:
        return self.procs[name].wait()

    def close(self) -> None:
        for p in self.procs.values():
            if p.popen.poll() is None:
                p.popen.kill()  # our own child, by its pid
                p.popen.wait()


class Finished(dict):
    """{name: Result} of commands run by :func:`helpers.run_mains`; ``wait(name)`` as
    :class:`Runs`."""

    def wait(self, name: str) -> Result:
        return self[name]


def forked(cases: dict, folder: Path, env: dict) -> Finished:
    """``cases`` ({name: argv}) run by :func:`helpers.run_mains`, as :class:`Result` s."""
    res = run_mains(cases, folder, env=env, timeout=TIMEOUT)
    nan = float("nan")
    return Finished({k: Result(k, cases[k], rc, so, se, nan, nan)
                     for k, (rc, so, se) in res.items()})


def one_error_line(res: Result, *, only_line: bool = True) -> str:
    """The single ``error:`` line of ``res``, the last of its stderr (the only one if
    ``only_line``); no traceback."""
    assert "Traceback" not in res.stderr, res
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("error:")]
    assert len(errors) == 1 and lines[-1] == errors[0], res
    if only_line:
        assert len(lines) == 1, res
    return errors[0]


def orbax_file_names() -> set[str]:
    """Basenames of the orbax package's modules that no module of ours shares."""
    import orbax

    names = {f for p in orbax.__path__ for _, _, files in os.walk(p) for f in files
             if f.endswith(".py")}
    own = {f for d in ("pidio_jax", "experiments") for _, _, files in os.walk(REPO / d)
           for f in files}
    return names - own


def param_leaves(model) -> list[np.ndarray]:
    import jax
    from flax import nnx

    return [np.asarray(x) for x in jax.tree.leaves(nnx.state(model, nnx.Param))]


def metric_keys(workdir: Path) -> collections.Counter:
    with open(workdir / "metrics.jsonl") as f:
        return collections.Counter((r["split"], r["step"]) for r in map(json.loads, f))


def checkpoint_steps(workdir: Path) -> list[int]:
    folder = workdir / "checkpoints"
    return sorted(int(n) for n in os.listdir(folder) if n.isdigit()) if folder.is_dir() else []


# -------------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("cli")


@pytest.fixture(scope="module")
def runs(base, data_cache, jax_cache):
    env = {k: v for k, v in os.environ.items() if k not in ("KITTI_RAW_ROOT", "OXIOD_ROOT")}
    env.update(PIDIO_CACHE=data_cache,
               JAX_COMPILATION_CACHE_DIR=jax_cache,
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
    r = Runs(base, env)
    yield r
    r.close()


def start_reference(runs: Runs) -> Proc:
    """An uninterrupted tiny training run (the first to need data: it fills both caches)."""
    return runs.start("reference", "experiments.train", *TINY, f"--config.num_epochs={EPOCHS}",
                      f"--workdir={runs.base / 'reference'}")


@pytest.fixture(scope="module")
def quick(runs, base) -> Finished:
    """The user-error and --help commands (no data, no training), run together beside the
    reference run."""
    (base / "empty_workdir").mkdir()
    start_reference(runs)
    train, repro = "experiments.train", "experiments.reproduce"
    cases = {
        "help_train": (train, "--help"),
        "help_reproduce": (repro, "--help"),
        "unknown_field": (train, *TINY, "--config.learning_rate=1e3",
                          f"--workdir={base / 'unknown_field'}"),
        "no_config": (train, "--config=nonexist.py", f"--workdir={base / 'no_config'}"),
        "no_config_empty": (train, "--config=nonexist.py", f"--workdir={base / 'empty_workdir'}"),
        "kitti": (train, "--config=experiments/configs/kitti.py:accurate",
                  f"--workdir={base / 'kitti'}"),
        "reproduce_bogus": (repro, "--domain=synthetic_driving",
                            f"--workdir={base / 'reproduce_bogus'}", "--quick",
                            "--config.bogus=1"),
        # parses the split tuple, then stops at the (deliberately) bad data.seed before any data
        "reproduce_splits": (repro, "--domain=synthetic_driving",
                             f"--workdir={base / 'reproduce_splits'}", "--quick",
                             "--config.data.splits.test=('drive_05',)", "--config.data.seed=-1"),
        # an OxIOD-only field parses; the missing root is then the error
        "reproduce_oxiod": (repro, "--domain=oxiod", f"--workdir={base / 'reproduce_oxiod'}",
                            "--quick", "--config.data.align_vicon=False"),
    }
    for name, flag in BAD_FIELDS:
        cases[f"bad_{name}"] = (train, *TINY, flag, f"--workdir={base / ('bad_' + name)}")
    return forked(cases, base / "quick_logs", runs.env)


@pytest.fixture(scope="module")
def reference(runs) -> tuple[Path, Result]:
    res = start_reference(runs).wait()
    assert res.rc == 0, res
    return runs.base / "reference", res


class Later:
    """The commands that need the reference run's warm caches, run (:func:`forked`) in a
    thread while the lock test goes on; ``wait(name)`` gives a command's :class:`Result`."""

    def __init__(self, runs: Runs):
        b = runs.base
        cases = {
            # with a split tuple (the test split alone), recorded in its config.json
            "diverging": ("experiments.train", *TINY, *DIVERGING,
                          "--config.data.splits.test=('drive_05',)",
                          f"--workdir={b / 'diverging'}"),
            # 0 epochs keeps it cheap (no training)
            "reproduce": ("experiments.reproduce", "--domain=synthetic_driving",
                          f"--workdir={b / 'reproduce'}", "--quick",
                          "--config.num_epochs=0", "--config.data.size=small",
                          "--config.data.window=40", "--config.max_train_windows=64",
                          "--config.max_val_windows=16", "--config.model.hidden=16",
                          "--config.model.fc_features=(16,)"),
            # a missing step: it opens the checkpoints and stops (a full evaluation would cost
            # ~15 s of CPU compiling the test-sequence shapes)
            "evaluate": ("experiments.evaluate", f"--workdir={b / 'reference'}",
                         "--checkpoint=999"),
        }
        self._out: dict = {}
        self._thread = threading.Thread(target=self._run, args=(cases, b / "later_logs",
                                                                runs.env))
        self._thread.start()

    def _run(self, cases, folder, env):
        try:
            self._out["res"] = forked(cases, folder, env)
        except BaseException as e:  # noqa: BLE001 - re-raised by wait()
            self._out["error"] = e

    def wait(self, name: str) -> Result:
        self._thread.join(TIMEOUT + 120)
        if "error" in self._out:
            raise self._out["error"]
        return self._out["res"][name]


@pytest.fixture(scope="module")
def later(runs, reference) -> Later:
    return Later(runs)


# ----------------------------------------------------------------------------- user errors


@pytest.mark.slow  # runs the mains in subprocesses beside a training
def test_unknown_field_is_one_line_with_a_suggestion(quick, base):
    res = quick.wait("unknown_field")
    assert res.rc == 2, res
    line = one_error_line(res)
    assert "learning_rate" in line and "optim.lr" in line, res
    assert not (base / "unknown_field").exists()


@pytest.mark.slow  # runs the mains in subprocesses beside a training
def test_missing_config_file_is_one_line_and_leaves_the_workdir_alone(quick, base):
    for name in ("no_config", "no_config_empty"):
        res = quick.wait(name)
        assert res.rc == 2, res
        assert "nonexist.py" in one_error_line(res), res
    assert not (base / "no_config").exists()
    assert os.listdir(base / "empty_workdir") == []


@pytest.mark.slow  # runs the mains in processes beside a training
@pytest.mark.parametrize("name", ["help_train", "help_reproduce"])
def test_help_lists_modes_variants_and_domains(quick, name):
    res = quick.wait(name)
    assert res.rc == 0, res
    assert "Traceback" not in res.stderr, res
    text = res.stdout + res.stderr
    missing = [w for w in MODES + VARIANTS + DOMAINS if not re.search(rf"\b{w}\b", text)]
    assert not missing, (missing, res)


@pytest.mark.slow  # runs the mains in subprocesses beside a training
def test_missing_kitti_root_names_the_variable_and_the_field(quick, base):
    res = quick.wait("kitti")
    assert res.rc == 2, res
    line = one_error_line(res)
    assert "KITTI_RAW_ROOT" in line and "--config.data.root" in line, res
    assert not (base / "kitti").exists()


@pytest.mark.slow  # runs the mains in subprocesses beside a training
def test_reproduce_unknown_field_is_one_line(quick, base):
    res = quick.wait("reproduce_bogus")
    assert res.rc == 2, res
    assert "bogus" in one_error_line(res), res
    assert not (base / "reproduce_bogus").exists()


#: (name, flag) of config values the schema refuses before any data is loaded.
BAD_FIELDS = (
    ("source", "--config.data.source=nope"),
    ("size", "--config.data.size=huge"),
    ("seed", "--config.data.seed=-1"),
    ("val_fraction", "--config.data.val_fraction=1.5"),
    ("b1", "--config.optim.b1=5"),
)


@pytest.mark.parametrize("name,flag", BAD_FIELDS, ids=[n for n, _ in BAD_FIELDS])
def test_bad_field_value_is_refused_naming_it_in_process(monkeypatch, name, flag):
    """The flag parsed as train parses it (``--config=<file>`` and the override, on a
    FlagValues of its own), then the schema's error as the CLI reports it (:func:`cli.failure`):
    status 2, ``config field <field>=<value>: must be ...``."""
    from absl import flags
    from ml_collections import config_flags

    argv = ["train", *TINY, flag]
    monkeypatch.setattr(sys, "argv", argv)  # the config flag defines its overrides' flags
    fv = flags.FlagValues()
    config_flags.DEFINE_config_file("config", flag_values=fv)
    fv(cli.last_overrides(argv, "config", fv))
    with pytest.raises(ConfigError) as e:
        schema.validate(fv.config)
    field, value = flag[len("--config."):].split("=")
    code, line = cli.failure(e.value)
    assert code == 2 and line.startswith(f"config field {field}=") and "\n" not in line, line
    assert value in line and ": must be " in line, line


@pytest.mark.slow  # runs the mains in subprocesses beside a training
@pytest.mark.parametrize("name,flag", BAD_FIELDS, ids=[n for n, _ in BAD_FIELDS])
def test_bad_field_value_is_one_line_naming_it(quick, name, flag):
    res = quick.wait(f"bad_{name}")
    assert res.rc == 2, res
    field, value = flag[len("--config."):].split("=")
    line = one_error_line(res)
    assert line.startswith(f"error: config field {field}="), res
    assert value in line and ": must be " in line, res


@pytest.mark.slow  # runs the mains in subprocesses beside a training
def test_reproduce_takes_split_tuples(quick):
    res = quick.wait("reproduce_splits")
    assert res.rc == 2, res
    assert "config field data.seed=-1: must be an integer >= 0" in one_error_line(res), res


@pytest.mark.slow  # runs the mains in subprocesses beside a training
def test_reproduce_takes_the_chosen_domains_fields(quick):
    res = quick.wait("reproduce_oxiod")
    assert res.rc == 2, res
    line = one_error_line(res, only_line=False)  # after the line that starts the first model
    assert "OXIOD_ROOT" in line and "align_vicon" not in line, res


@pytest.mark.slow  # runs the mains in subprocesses beside a training
def test_train_takes_a_split_tuple(later, base):
    """The diverging run was given ``--config.data.splits.test=('drive_05',)``: it trained
    (until it diverged, exit 1, no parse error) with that split, recorded in config.json."""
    res = later.wait("diverging")
    assert res.rc == 1, res
    with open(base / "diverging" / "config.json") as f:
        assert json.load(f)["data"]["splits"]["test"] == ["drive_05"]


# ------------------------------------------------------------------------------ quiet logs


@pytest.mark.slow  # runs the mains in subprocesses beside a training
def test_training_prints_no_backend_probing_or_orbax_info(reference):
    _, res = reference
    assert "trained" in res.stdout, res
    assert "Unable to initialize backend" not in res.stderr, res
    orbax = orbax_file_names()
    noisy = [ln for ln in res.stderr.splitlines()
             if (m := LOG_LINE.match(ln)) and m.group(1) == "I" and m.group(2) in orbax]
    assert not noisy, noisy[:5]


# -------------------------------------------------------------------- lock, kill and resume


@pytest.mark.slow  # runs the mains in subprocesses beside a training
def test_second_run_is_refused_and_a_killed_run_resumes_bitwise(runs, reference, later, base):
    ref_dir, _ = reference  # the later commands go on meanwhile (their tests collect them)
    workdir = base / "locked"
    argv = ("experiments.train", *TINY, f"--config.num_epochs={EPOCHS}", f"--workdir={workdir}")
    lock = workdir / ".lock"

    a = runs.start("run_a", *argv)
    deadline = time.monotonic() + TIMEOUT
    while not (lock.exists() and checkpoint_steps(workdir)):
        if a.popen.poll() is not None:
            pytest.fail(f"run A ended before its first checkpoint: {a.wait()!r}")
        if time.monotonic() > deadline:
            pytest.fail(f"run A wrote no checkpoint in {TIMEOUT}s: {a.stderr()[-3000:]}")
        time.sleep(0.02)
    os.kill(a.pid, signal.SIGSTOP)  # A holds the lock, frozen mid-run
    try:
        assert a.popen.poll() is None, f"run A finished before it was stopped: {a.wait()!r}"
        steps_a = checkpoint_steps(workdir)
        assert steps_a and steps_a[-1] < EPOCHS * STEPS_PER_EPOCH, steps_a
        before = sorted((p.name, p.stat().st_mtime_ns) for p in workdir.rglob("*"))
        b = runs.start("run_b", *argv).wait()
        after = sorted((p.name, p.stat().st_mtime_ns) for p in workdir.rglob("*"))
    finally:
        os.kill(a.pid, signal.SIGKILL)
        a.popen.wait()
    assert b.rc == 2, b
    line = one_error_line(b)
    assert str(workdir) in line and f"pid {a.pid}" in line, b
    assert before == after, "run B changed the workdir of run A"
    assert lock.exists()  # left behind by the killed run

    c = runs.start("run_c", *argv).wait()
    assert c.rc == 0, c
    assert "Traceback" not in c.stderr, c
    assert "stale lock" in c.stderr, c
    assert re.search(r"resumed from checkpoint step \d+", c.stderr), c
    assert not lock.exists()


    model_c, info_c = ckpt.load_model(str(workdir), which="latest")
    model_r, info_r = ckpt.load_model(str(ref_dir), which="latest")
    assert info_c["step"] == info_r["step"] == EPOCHS * STEPS_PER_EPOCH
    for x, y in zip(param_leaves(model_c), param_leaves(model_r), strict=True):
        np.testing.assert_array_equal(x, y)
    counts = metric_keys(workdir)
    assert max(counts.values()) == 1, [k for k, n in counts.items() if n > 1]
    assert set(counts) == set(metric_keys(ref_dir))


# ------------------------------------------------------------------------------ divergence


@pytest.mark.slow  # runs the mains in subprocesses beside a training
def test_divergence_is_one_line_and_no_checkpoint_is_non_finite(runs, later):
    res = later.wait("diverging")
    assert res.rc == 1, res
    line = one_error_line(res, only_line=False)
    assert re.search(r"\bstep \d+", line) and re.search(r"\bepoch \d+", line), line
    assert re.search(r"\b(nan|-?inf)\b", line), line
    workdir = runs.base / "diverging"

    for s in checkpoint_steps(workdir):  # one, of epoch 1, with this config on this machine
        model, info = ckpt.load_model(str(workdir), which=s)
        assert info["step"] == s
        assert all(np.isfinite(x).all() for x in param_leaves(model)), f"step {s} is not finite"


# ---------------------------------------------------------------- reproduce and evaluate


@pytest.mark.slow  # runs the mains in subprocesses beside a training
def test_reproduce_accepts_config_overrides(runs, later):
    res = later.wait("reproduce")
    out = runs.base / "reproduce"
    run_dir = out / "raw_seed0"
    # 0 epochs: the first model trains no step, so its evaluation finds no checkpoint, a user
    # error that stops the run before the other models and the tables
    assert res.rc == 2, res
    assert one_error_line(res, only_line=False) == (
        f"error: no checkpoint in {run_dir / 'checkpoints'}: train into this workdir first"), res
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == ["raw_seed0"], res
    assert not (out / "results.json").exists() and not (out / "results.md").exists()
    assert checkpoint_steps(run_dir) == []
    assert not (run_dir / "results.json").exists() and not (run_dir / ".lock").exists()
    # the overrides were applied all the same
    with open(run_dir / "config.json") as f:
        cfg = json.load(f)
    assert cfg["num_epochs"] == 0 and cfg["data"]["window"] == 40, cfg
    assert cfg["model"]["hidden"] == 16 and cfg["model"]["fc_features"] == [16], cfg
    assert cfg["mode"] == "raw" and cfg["max_train_windows"] == 64, cfg


@pytest.mark.slow  # runs the mains in subprocesses beside a training
def test_evaluate_prints_no_read_only_warning(later):
    res = later.wait("evaluate")
    assert res.rc == 2, res
    assert "999" in one_error_line(res), res
    assert "Given directory is read only" not in res.stderr + res.stdout, res
