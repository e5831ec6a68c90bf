"""One config check for every entry point: the same bad ``config.json`` in a workdir is the same
one line (exit status 2) from train, evaluate, predict, export, reproduce and describe_data
(each command its own process, :func:`helpers.run_mains`), and the same line from
:func:`pidio_jax.workdir.load_valid_config`, which those commands read the workdir with."""

import json
import os

import pytest
import recording_fixtures as rf
from helpers import run_mains

from experiments.configs import recordings as recordings_config
from pidio_jax import data, schema
from pidio_jax import workdir as wd
from pidio_jax.data import synthetic
from pidio_jax.errors import ConfigError

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
#: The faults planted in a valid config.json, and the words of the schema's line for each.
FAULTS = {
    "unknown field": lambda d: d.update(bogus_field=1),
    "string for a number": lambda d: d.update(batch_size="16"),
}
#: The one line of each fault (after ``error: <config.json>: ``).
EXPECTED = {
    "unknown field": "the config has no field 'bogus_field' (a field of no version of the "
                     "config; see docs/configuration.md)",
    "string for a number": "config field batch_size='16': must be an integer >= 1, not a string",
}
RUN = "raw_seed0"  # the run dir experiments.reproduce trains the first model in


def _commands(base, root):
    work = os.path.join(base, RUN)
    return {
        "train": ["experiments.train", "--config=experiments/configs/recordings.py:raw,quick",
                  f"--config.data.root={root}", f"--workdir={work}"],
        "evaluate": ["experiments.evaluate", f"--workdir={work}"],
        "predict": ["experiments.predict", f"--workdir={work}",
                    f"--input={os.path.join(root, 'a_walk.csv')}",
                    f"--out={os.path.join(base, 'out.tum')}"],
        "export": ["experiments.export", f"--workdir={work}",
                   f"--out={os.path.join(base, 'model.jaxexport')}"],
        "reproduce": ["experiments.reproduce", "--domain=recordings", "--quick", "--models=raw",
                      f"--config.data.root={root}", f"--workdir={base}"],
        "describe_data": ["experiments.describe_data", f"--workdir={work}"],
    }


@pytest.fixture(scope="module")
def valid(tmp_path_factory):
    """A recordings folder and the valid, resolved config.json of a run on it."""
    base = tmp_path_factory.mktemp("entry")
    root = base / "recs"
    root.mkdir()
    for i, name in enumerate(("a_walk", "b_walk")):
        seq = synthetic.simulate_sequence("handheld", 6.0, rate_hz=100, seed=3 + i)
        rf.write_seq("csv_tum", str(root / name), seq)
    c = recordings_config.get_config("raw,quick")
    c.data.root, c.data.cache_dir = str(root), ""
    data.resolve(c.data)
    schema.validate(c)
    return str(root), wd.config_to_dict(c)


ENTRIES = ("train", "evaluate", "predict", "export", "reproduce", "describe_data")


def _plant(base, config, fault) -> str:
    """``config`` with ``fault`` written as ``<base>/<RUN>/config.json``; returns its path."""
    bad = json.loads(json.dumps(config))
    FAULTS[fault](bad)
    work = os.path.join(base, RUN)
    os.makedirs(work)
    path = os.path.join(work, wd.CONFIG_FILE)
    with open(path, "w") as f:
        f.write(json.dumps(bad))
    return path


@pytest.mark.parametrize("fault", sorted(FAULTS))
def test_the_workdir_reader_refuses_the_bad_config_json(valid, tmp_path, fault):
    """The reader every entry point validates a workdir with, in-process: the same line."""
    _, config = valid
    path = _plant(str(tmp_path), config, fault)
    with pytest.raises(ConfigError) as e:
        wd.load_valid_config(os.path.dirname(path))
    assert str(e.value) == f"{path}: {EXPECTED[fault]}"


@pytest.fixture(scope="module")
def commands(valid, tmp_path_factory):
    """Every (entry, fault) command, each in its own workdir and process, run together:
    {(entry, fault): (exit status, stderr, config.json path, its text, the workdir's files)}."""
    root, config = valid
    cases, planted = {}, {}
    for fault in sorted(FAULTS):
        for entry in ENTRIES:
            base = str(tmp_path_factory.mktemp(f"{entry}_{fault.replace(' ', '_')}"))
            path = _plant(base, config, fault)
            name = f"{entry}-{fault.replace(' ', '_')}"
            cases[name] = _commands(base, root)[entry]
            planted[name] = (entry, fault, base, path, open(path).read(),
                             sorted(os.listdir(os.path.dirname(path))))
    env = {**os.environ, "JAX_PLATFORMS": "cpu",
           "PIDIO_CACHE": str(tmp_path_factory.mktemp("cache"))}
    res = run_mains(cases, tmp_path_factory.mktemp("logs"), env=env)
    out = {}
    for name, (entry, fault, _base, path, text, before) in planted.items():
        rc, stdout, stderr = res[name]
        out[entry, fault] = (rc, stdout + stderr, stderr, path, text, before)
    return out


@pytest.mark.slow  # twelve commands (one interpreter's imports, forked)
@pytest.mark.parametrize("fault", sorted(FAULTS))
@pytest.mark.parametrize("entry", ENTRIES)
def test_every_entry_point_refuses_the_same_bad_config_json(commands, entry, fault):
    rc, both, stderr, path, text, before = commands[entry, fault]
    lines = [ln for ln in stderr.splitlines() if ln.startswith("error: ")]
    assert rc == 2, both
    assert lines == [f"error: {path}: {EXPECTED[fault]}"], stderr
    with open(path) as f:
        assert f.read() == text
    work = os.path.dirname(path)
    assert sorted(n for n in os.listdir(work) if n != wd.LOG_FILE) == before
