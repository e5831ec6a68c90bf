"""One config check for every entry point: the same bad ``config.json`` in a workdir is the same
one line (exit status 2) from train, evaluate, predict, export, reproduce and describe_data."""

import json
import os
import subprocess
import sys

import pytest
import recording_fixtures as rf

from experiments.configs import recordings as recordings_config
from pidio_jax import data, schema
from pidio_jax import workdir as wd
from pidio_jax.data import synthetic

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


@pytest.mark.slow
@pytest.mark.parametrize("fault", sorted(FAULTS))
@pytest.mark.parametrize("entry", ["train", "evaluate", "predict", "export", "reproduce",
                                   "describe_data"])
def test_every_entry_point_refuses_the_same_bad_config_json(valid, tmp_path, entry, fault):
    root, config = valid
    plant = FAULTS[fault]
    bad = json.loads(json.dumps(config))
    plant(bad)
    work = tmp_path / RUN
    work.mkdir()
    path = work / wd.CONFIG_FILE
    path.write_text(json.dumps(bad))
    before = sorted(os.listdir(work))
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "PIDIO_CACHE": str(tmp_path / "cache")}
    p = subprocess.run([sys.executable, "-m", *_commands(str(tmp_path), root)[entry]], cwd=ROOT,
                       env=env, text=True, capture_output=True, timeout=300)
    lines = [ln for ln in p.stderr.splitlines() if ln.startswith("error: ")]
    assert p.returncode == 2, p.stdout + p.stderr
    assert lines == [f"error: {path}: {EXPECTED[fault]}"], p.stderr
    assert path.read_text() == json.dumps(bad)
    assert sorted(n for n in os.listdir(work) if n != wd.LOG_FILE) == before
