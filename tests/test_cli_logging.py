"""Console and workdir logs of the command-line mains (experiments.cli)."""

import os
import re
import subprocess
import sys
import textwrap

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
#: absl's prefix: level letter, date, time, thread id, file:line]
ABSL_PREFIX = re.compile(r"^[IWEF]\d{4} \d\d:\d\d:\d\d\.\d+ +\d+ \S+:\d+\] ", re.M)


def _run(tmp_path, *flags):
    """A tiny absl main under cli.run that logs at each level into --workdir=tmp_path/wd."""
    script = textwrap.dedent("""
        from absl import flags, logging
        from experiments import cli
        flags.DEFINE_string("workdir", None, "")
        FLAGS = flags.FLAGS

        def main(argv):
            logging.debug("diagnostic detail")
            logging.info("before the workdir exists")
            import os
            os.makedirs(FLAGS.workdir)
            logging.info("epoch 1 done")
            logging.warning("something odd")

        cli.run(main, config_flag=None)
    """)
    wd = tmp_path / "wd"
    proc = subprocess.run([sys.executable, "-c", script, f"--workdir={wd}", *flags], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return proc.stderr, (wd / "log.txt").read_text()


def test_console_drops_the_absl_prefix_and_the_log_file_keeps_it(tmp_path):
    console, log = _run(tmp_path)
    lines = console.splitlines()
    assert "before the workdir exists" in lines and "epoch 1 done" in lines
    assert "warning: something odd" in lines
    assert not ABSL_PREFIX.search(console)
    assert "diagnostic detail" not in console  # diagnostics only under --verbose
    # the file has every record, with the prefix, also those logged before the workdir existed
    for msg in ("diagnostic detail", "before the workdir exists", "epoch 1 done", "something odd"):
        assert re.search(ABSL_PREFIX.pattern + re.escape(msg), log, re.M), msg


@pytest.mark.slow  # over 2 CPU-s (the fast tier's budget)
def test_verbose_shows_the_diagnostics(tmp_path):
    console, _ = _run(tmp_path, "--verbose")
    assert "diagnostic detail" in console.splitlines()


def test_a_planted_symlink_log_is_not_written_through(tmp_path):
    precious = tmp_path / "precious.txt"
    precious.write_text("keep me\n")
    script_wd = tmp_path / "wd"
    script_wd.mkdir()
    os.symlink(precious, script_wd / "log.txt")
    script = textwrap.dedent("""
        from absl import flags, logging
        from experiments import cli
        flags.DEFINE_string("workdir", None, "")

        def main(argv):
            logging.info("hello")

        cli.run(main, config_flag=None)
    """)
    proc = subprocess.run([sys.executable, "-c", script, f"--workdir={script_wd}"], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert precious.read_text() == "keep me\n"
    assert "not writing the log file" in proc.stderr


@pytest.mark.slow  # over 2 CPU-s (the fast tier's budget)
def test_warnings_print_their_message_without_the_source_line(tmp_path):
    """A Python warning (how the readers report a repair) is one ``warning: <message>`` line on
    the console, without Python's ``file:line: UserWarning:`` prefix and the source line of
    the ``warnings.warn`` call, and is kept in the workdir's log file."""
    script = textwrap.dedent("""
        import os
        import warnings
        from absl import flags
        from experiments import cli
        flags.DEFINE_string("workdir", None, "")
        FLAGS = flags.FLAGS

        def main(argv):
            os.makedirs(FLAGS.workdir)
            warnings.warn("imu1.csv, line 7: a repaired value")  # SOURCE-LINE-MARK

        cli.run(main, config_flag=None)
    """)
    wd = tmp_path / "wd"
    proc = subprocess.run([sys.executable, "-c", script, f"--workdir={wd}"], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.splitlines() == ["warning: imu1.csv, line 7: a repaired value"]
    log = (wd / "log.txt").read_text()
    assert re.search(ABSL_PREFIX.pattern + re.escape("imu1.csv, line 7: a repaired value"), log,
                     re.M)
    assert "SOURCE-LINE-MARK" not in log
