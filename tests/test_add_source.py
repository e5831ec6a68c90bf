"""A source is two files: the module with its entry and its config file, as "Add a source" in
``docs/datasets.md`` shows them. The page's two files are written to a temporary folder (no
file of the repository is edited), found by their names, trained for one step and evaluated."""

import json
import os
import pathlib
import re
import subprocess
import sys

import numpy as np
import pytest

from pidio_jax import fileio, registry, schema, workdir
from pidio_jax.data import get_data_config, load_splits, simulate_sequence
from pidio_jax.data import sources as data_sources

ROOT = pathlib.Path(__file__).resolve().parents[1]
#: The page's files: the python blocks whose first line is ``# ---- <path>``.
_FILE_BLOCK = re.compile(r"^```python\n# ---- (?P<path>\S+)\n(?P<code>.*?)^```$", re.M | re.S)


def page_files() -> dict[str, str]:
    """{path: code} of the files "Add a source" in docs/datasets.md says to write."""
    text = (ROOT / "docs" / "datasets.md").read_text(encoding="utf-8")
    section = text[text.index("## Add a source"):]
    section = section[:section.find("\n## ", 1)] if "\n## " in section[1:] else section
    return {m.group("path"): m.group("code") for m in _FILE_BLOCK.finditer(section)}


@pytest.fixture
def two_files(tmp_path, monkeypatch):
    """The page's module on the path (as ``npz_folder.py`` in a folder of its own) and its
    config file outside the repository; three recordings of 12 s; the registry as it was
    afterwards."""
    files = page_files()
    assert sorted(files) == ["experiments/configs/npz_folder.py", "npz_folder.py"]
    code = tmp_path / "code"
    code.mkdir()
    (code / "npz_folder.py").write_text(files["npz_folder.py"])
    (code / "npz_folder_config.py").write_text(files["experiments/configs/npz_folder.py"])
    monkeypatch.syspath_prepend(str(code))
    monkeypatch.delitem(sys.modules, "npz_folder", raising=False)
    monkeypatch.setattr(registry, "REGISTRY", dict(registry.REGISTRY))
    monkeypatch.setattr(data_sources, "REGISTRY", registry.REGISTRY)
    recs = tmp_path / "recs"
    recs.mkdir()
    seqs = {}
    for i in (1, 2, 3):
        s = simulate_sequence("handheld", 12.0, index=i, seed=3)
        acc = s.acc / 9.80665 if i == 3 else s.acc  # walk_3 in g, read with data.acc_in_g
        np.savez(recs / f"walk_{i}.npz", t=s.t, gyro=s.gyro, acc=acc, rot=s.rot, pos=s.pos)
        seqs[f"walk_{i}"] = s
    return code, recs, seqs


def _config_file(path: pathlib.Path, arg: str):
    import importlib.util

    spec = importlib.util.spec_from_file_location("npz_folder_config", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.get_config(arg)


def test_the_page_s_module_is_found_by_its_name_and_loads(two_files):
    code, recs, seqs = two_files
    assert "npz_folder" not in registry.names()
    config = _config_file(code / "npz_folder_config.py", "raw,quick")
    assert "npz_folder" in registry.names()  # found when its config was built
    d = config.data
    assert (d.source, d.domain, d.rate_hz, d.window, d.chunk, d.acc_in_g) == (
        "npz_folder", "handheld", 100, 200, 10, False)
    assert d.splits.train == ("walk_1", "walk_2") and d.splits.test == ("walk_3",)
    d.root, d.cache_dir = str(recs), ""
    schema.validate(config)  # the schema checks the source's own field
    with config.ignore_type():
        config.data.acc_in_g = "no"
    with pytest.raises(schema.ConfigError, match=r"data\.acc_in_g='no': must be True or False"):
        schema.validate(config)
    with config.ignore_type():
        config.data.acc_in_g = False
    d.window = 40  # 0.4 s windows: 12 s recordings have validation tails
    got = load_splits(d)
    assert [s.name for s in got["train"]] == ["walk_1", "walk_2"]
    assert [s.name for s in got["test"]] == ["walk_3"]
    np.testing.assert_array_equal(got["train"][0].gyro[:10], seqs["walk_1"].gyro[:10])
    d.acc_in_g = True  # the field reaches the reader: walk_3 was written in g
    np.testing.assert_allclose(load_splits(d)["test"][0].acc, seqs["walk_3"].acc, rtol=1e-12)
    assert get_data_config("npz_folder").root == os.environ.get("NPZ_FOLDER_ROOT", "")


def test_a_saved_config_finds_the_page_s_module_again(two_files, tmp_path, monkeypatch):
    """A workdir's config.json (saved before the source's field existed) read in a process that
    has not imported the module: the name finds it, the field reads its since."""
    code, recs, _ = two_files
    config = _config_file(code / "npz_folder_config.py", "raw")
    config.data.root = str(recs)
    saved = workdir.config_to_dict(config)
    del saved["data"]["acc_in_g"]
    wd = tmp_path / "w"
    wd.mkdir()
    fileio.write_json(str(wd / workdir.CONFIG_FILE), saved)
    monkeypatch.delitem(registry.REGISTRY, "npz_folder")
    monkeypatch.delitem(sys.modules, "npz_folder")
    loaded = workdir.load_valid_config(str(wd))
    assert (loaded.data.source, loaded.data.acc_in_g) == ("npz_folder", False)
    assert registry.get("npz_folder").description == "recordings saved as <id>.npz"


@pytest.mark.slow
def test_the_page_s_two_files_train_and_evaluate_from_the_command_line(two_files, tmp_path):
    """One training step (16 windows, hidden 8) from the config file the page gives, and the
    evaluation of its test recording."""
    code, recs, _ = two_files
    env = {**os.environ, "PIDIO_CACHE": str(tmp_path / "cache"), "JAX_PLATFORMS": "cpu",
           "PYTHONPATH": os.pathsep.join(p for p in (str(code), str(ROOT),
                                                     os.environ.get("PYTHONPATH", "")) if p)}
    work = str(tmp_path / "w")

    def run(*args):
        p = subprocess.run([sys.executable, "-m", *args], cwd=ROOT, env=env, text=True,
                           capture_output=True, timeout=600)
        assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-4000:]
        return p.stdout + p.stderr

    run("experiments.train", f"--config={code / 'npz_folder_config.py'}:raw",
        f"--config.data.root={recs}", f"--workdir={work}", "--config.data.window=40",
        "--config.model.hidden=8", "--config.model.fc_features=(8,)",
        "--config.batch_size=16", "--config.max_train_windows=16",
        "--config.max_val_windows=4", "--config.num_epochs=1", "--config.log_every_steps=1",
        "--evaluate")
    saved = json.load(open(os.path.join(work, "config.json")))
    assert (saved["data"]["source"], saved["data"]["acc_in_g"]) == ("npz_folder", False)
    metrics = [json.loads(line) for line in open(os.path.join(work, "metrics.jsonl"))]
    assert max(m.get("step", 0) for m in metrics) == 1  # one step: 16 windows, batch 16
    results = json.load(open(os.path.join(work, "results.json")))
    assert list(results["sequences"]) == ["walk_3"]
    assert np.isfinite(results["average"]["ate"])
