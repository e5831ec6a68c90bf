"""The pretrained models shipped in the package (``pretrained:NAME``, pidio_jax.pretrained):
each loads and follows a fixture recording of its own domain far better than standing still;
the manifest's digests, sizes and file lists match the files (recomputed here); a changed file
and an unknown name are one-line errors; ``evaluate`` writes into a folder of its own, never the
package's; one fine-tuning step from a shipped model on a recording folder starts from its
weights; the built wheel and sdist carry the models."""

import hashlib
import json
import os
import shutil
import subprocess
import sys
import tarfile
import zipfile

import numpy as np
import pytest
import recording_fixtures as rf

from pidio_jax import pretrained
from pidio_jax.data import synthetic
from pidio_jax.data.recordings import read_recording
from pidio_jax.errors import ConfigError, WorkdirError
from pidio_jax.predictor import load_predictor

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PACKAGE = os.path.join(REPO, "pidio_jax", "pretrained")
with open(os.path.join(PACKAGE, "manifest.json"), encoding="utf-8") as _f:
    MANIFEST = json.load(_f)["models"]
NAMES = sorted(MANIFEST)
#: Each shipped model's fixture recording (a synthetic domain, simulate_sequence's name) and
#: the largest share of standing still's position error its trajectory may have there: the
#: specialists follow their domain closely; flight and general are weak models
#: (docs/pretrained.md) that only beat standing still (flight on a flight, general on a drive).
FOLLOW = {"handheld": ("handheld", 0.3), "driving": ("driving", 0.3),
          "flight": ("aggressive", 1.0), "general": ("driving", 1.0)}
DOMAIN = {name: domain for name, (domain, _) in FOLLOW.items()}
MAX_BYTES = 2 * 1024 * 1024


def walk_digest(folder):
    """The manifest's content digest, recomputed: SHA-256 over the sorted relative paths, each
    with its byte count and bytes."""
    paths = []
    for root, _, files in os.walk(folder):
        paths += [os.path.relpath(os.path.join(root, f), folder).replace(os.sep, "/")
                  for f in files if "__pycache__" not in root]
    h, size = hashlib.sha256(), 0
    for rel in sorted(paths):
        data = open(os.path.join(folder, rel), "rb").read()  # noqa: SIM115
        h.update(f"{rel}\0{len(data)}\0".encode() + data)
        size += len(data)
    return "sha256:" + h.hexdigest(), size, sorted(paths)


def fixture_recording(tmp_path, domain, seconds=30.0, seed=11, index=5):
    """A CSV + TUM recording of a synthetic ``domain`` sequence with the domain's sensor noise
    (a seed and index of no training sequence), read back: the ImuSequence."""
    seq = synthetic.simulate_sequence(domain, seconds, seed=seed, index=index)
    path = rf.write_seq("csv_tum", str(tmp_path / f"{domain}_rec"), seq)
    return read_recording(path)[0]


def still_and_model_errors(predictor, seq):
    """RMS position error (m) of the model's trajectory (from the first true pose) and of
    standing still at the first true position, at the model's pose times."""
    pose0 = np.eye(4)
    pose0[:3, :3], pose0[:3, 3] = seq.rot[0], seq.pos[0]
    times, poses = predictor.trajectory(seq.t, seq.gyro, seq.acc, pose0, check_inputs=False)
    truth = np.stack([np.interp(times, seq.t, seq.pos[:, k]) for k in range(3)], axis=1)
    model = np.sqrt(np.mean(np.sum((poses[:, :3, 3] - truth) ** 2, axis=1)))
    still = np.sqrt(np.mean(np.sum((seq.pos[0] - truth) ** 2, axis=1)))
    return model, still


def test_the_shipped_models_are_the_documented_ones():
    assert {"handheld", "driving", "flight"} <= set(NAMES)
    assert pretrained.names() == NAMES


@pytest.mark.parametrize("name", NAMES)
def test_manifest_digest_size_and_files_match_the_package(name):
    entry = MANIFEST[name]
    digest, size, files = walk_digest(os.path.join(PACKAGE, name))
    assert entry["digest"] == digest
    assert entry["size_bytes"] == size <= MAX_BYTES
    assert entry["files"] == files
    assert "config.json" in files and any(f.startswith("checkpoints/") for f in files)
    assert "synthetic" in entry["training_data"] and "no real data" in entry["training_data"]
    assert len(entry["trained_at"]["commit"]) == 40
    assert set(entry["test"]) == {"handheld", "driving", "flight"}
    for numbers in entry["test"].values():
        assert numbers["average"] and all(np.isfinite(v) for v in numbers["average"].values())
    config = json.load(open(os.path.join(PACKAGE, name, "config.json")))  # noqa: SIM115
    assert config["model"]["uncertainty"] == "diagonal"
    assert config["mode"] == "accurate" and config["loss"] == "nll"
    assert config["nll_warmup_epochs"] > 0


@pytest.mark.slow  # per model: a checkpoint restore and the network's compilation (~5 s)
@pytest.mark.parametrize("name", NAMES)
def test_every_shipped_model_follows_a_recording_of_its_domain(name, tmp_path):
    seq = fixture_recording(tmp_path, DOMAIN[name])
    predictor = load_predictor(f"{pretrained.PREFIX}{name}")
    assert predictor.model.uncertainty == "diagonal" and predictor.rate_hz == 100.0
    model, still = still_and_model_errors(predictor, seq)
    assert np.isfinite(model) and model < FOLLOW[name][1] * still, (model, still)


def test_a_changed_file_is_one_line_naming_the_digest(tmp_path, monkeypatch):
    name = NAMES[0]
    copy = tmp_path / "pretrained"
    shutil.copytree(PACKAGE, copy)
    monkeypatch.setattr(pretrained, "package_dir", lambda: str(copy))
    assert pretrained.resolve(f"pretrained:{name}") == str(copy / name)
    victim = copy / name / MANIFEST[name]["files"][-1]
    data = bytearray(victim.read_bytes())
    data[len(data) // 2] ^= 1
    victim.write_bytes(bytes(data))
    with pytest.raises(WorkdirError) as e:
        load_predictor(f"pretrained:{name}")
    assert "\n" not in str(e.value) and "digest" in str(e.value) and "reinstall" in str(e.value)


def test_an_unknown_name_lists_the_shipped_models():
    with pytest.raises(WorkdirError) as e:
        load_predictor("pretrained:nope")
    msg = str(e.value)
    assert "\n" not in msg and "'nope'" in msg
    assert all(f"pretrained:{n}" in msg for n in NAMES)
    assert pretrained.resolve("/some/workdir") == "/some/workdir"
    from pidio_jax import checkpoint as ckpt

    with pytest.raises(WorkdirError) as e:  # config.init_from, before the config is read
        ckpt.init_from("pretrained:nope:best", None, None)
    assert str(e.value).startswith("config.init_from='pretrained:nope:best': unknown pretrained "
                                   "model 'nope'") and "\n" not in str(e.value)


@pytest.mark.slow  # two subprocesses (~5 s of imports)
def test_the_commands_refuse_an_unknown_name_and_list_the_models(tmp_path):
    """Two subprocesses started together (the CLI's one error line and exit status 2, and the
    listing of ``python -m experiments.pretrained``)."""
    csv = tmp_path / "in.csv"
    csv.write_text("t,wx,wy,wz,ax,ay,az\n0,0,0,0,0,0,9.8\n")
    run = dict(cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    bad = subprocess.Popen([sys.executable, "-m", "experiments.predict",
                            "--workdir=pretrained:nope", f"--input={csv}",
                            f"--out={tmp_path / 'out.tum'}"], **run)
    listing = subprocess.Popen([sys.executable, "-m", "experiments.pretrained"], **run)
    out, err = bad.communicate(timeout=300)
    assert bad.returncode == 2, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: unknown pretrained model 'nope'")
    assert all(f"pretrained:{n}" in lines[0] for n in NAMES)
    out, err = listing.communicate(timeout=300)
    assert listing.returncode == 0, err
    rows = out.strip().splitlines()
    assert len(rows) == len(NAMES)
    for row, name in zip(rows, NAMES, strict=True):
        assert row.startswith(f"pretrained:{name} ")
        assert f"{MANIFEST[name]['size_bytes'] / 1e6:.2f} MB" in row
        assert MANIFEST[name]["description"] in row


@pytest.mark.slow  # evaluates a model on two recordings, with its plots (~10 s)
def test_evaluate_writes_into_its_own_folder_never_the_package(tmp_path):
    from experiments import evaluating as evaluate

    name = NAMES[0]
    folder = pretrained.resolve(f"pretrained:{name}")
    with pytest.raises(ConfigError, match="--out"):
        evaluate.output_dir(f"pretrained:{name}", folder, None)
    with pytest.raises(ConfigError, match="inside a model shipped"):
        evaluate.output_dir(f"pretrained:{name}", folder, os.path.join(folder, "eval"))
    with pytest.raises(ConfigError, match="--out"):  # the folder named by its path
        evaluate.output_dir(folder, folder, None)
    recs = tmp_path / "recs"
    recs.mkdir()
    for i, rate in enumerate((100, 200)):  # the 200 Hz walk resampled to the model's 100 Hz
        seq = synthetic.simulate_sequence("handheld", 12.0, rate_hz=rate, seed=7, index=i,
                                          name=f"walk{i}")
        rf.write_seq("csv_tum", str(recs / f"walk{i}"), seq)
    before = walk_digest(folder)
    out = tmp_path / "eval"
    results = evaluate.evaluate_into(folder, str(out), recordings=str(recs))
    assert sorted(results["sequences"]) == ["walk0", "walk1"]
    assert all(np.isfinite(v["ate"]) for v in results["sequences"].values())
    assert (out / "results.json").is_file() and results["files"]
    assert all(str(out) in f for f in results["files"])
    assert walk_digest(folder) == before


@pytest.mark.slow  # one training step (data loading and the train step's compilation, ~30 s)
def test_one_fine_tuning_step_from_a_shipped_model(tmp_path):
    import jax
    from flax import nnx

    from experiments.configs import recordings
    from pidio_jax import checkpoint as ckpt
    from pidio_jax import training

    name = "general" if "general" in NAMES else "handheld"
    source = json.load(open(os.path.join(PACKAGE, name, "config.json")))  # noqa: SIM115
    recs = tmp_path / "recs"
    recs.mkdir()
    for i in range(2):  # at 200 Hz: resampled to the source model's 100 Hz
        seq = synthetic.simulate_sequence("handheld", 20.0, rate_hz=200, seed=3, index=i,
                                          name=f"walk{i}")
        rf.write_seq("csv_tum", str(recs / f"walk{i}"), seq)
    config = recordings.get_config("accurate")
    config.data.root = str(recs)
    config.data.cache_dir = str(tmp_path / "cache")
    config.data.val_fraction = 0.2  # a 4 s validation tail of the training walk
    for key in ("hidden", "fc_features", "uncertainty", "dropout"):
        config.model[key] = tuple(source["model"][key]) if key == "fc_features" \
            else source["model"][key]
    config.update(init_from=f"pretrained:{name}", batch_size=8, max_train_windows=8,
                  max_val_windows=8, num_epochs=1, loss="nll")  # one epoch of one step
    workdir = str(tmp_path / "finetuned")
    training.train_and_evaluate(config, workdir)
    start, start_info = ckpt.load_model(pretrained.resolve(f"pretrained:{name}"))
    tuned, info = ckpt.load_model(workdir, which="latest")
    assert info["step"] == 1
    assert info["config"].data.rate_hz == 100 and info["config"].data.resample_hz == 100
    a = nnx.to_pure_dict(nnx.state(start, nnx.Param))
    b = nnx.to_pure_dict(nnx.state(tuned, nnx.Param))
    delta = np.array([np.max(np.abs(np.asarray(x) - np.asarray(y)))
                      for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)])
    # one Adam step moves each weight by at most the learning rate (times 1 + eps), and some
    lr = float(config.optim.lr)
    assert delta.max() <= 1.01 * lr and delta.max() > 0.1 * lr, delta
    for k in info["norm"]:  # the source's normalisation (init_from_normalization="source")
        np.testing.assert_array_equal(info["norm"][k], start_info["norm"][k])


def _wheel_command(src, dist) -> list[str]:
    """``pip wheel`` of ``src``: in this environment when its setuptools builds wheels
    (``bdist_wheel``: setuptools >= 70.1 or the ``wheel`` package), else in pip's isolated
    build environment (which fetches the pyproject's build requirements)."""
    import importlib.util

    import setuptools

    local = (importlib.util.find_spec("wheel") is not None
             or tuple(int(x) for x in setuptools.__version__.split(".")[:2]) >= (70, 1))
    return [sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", str(dist),
            *(["--no-build-isolation"] if local else []), str(src)]


@pytest.mark.slow  # builds the wheel and the sdist (~30 s)
def test_the_wheel_and_the_sdist_carry_every_model(tmp_path):
    from setuptools import build_meta

    src, dist = tmp_path / "src", tmp_path / "dist"  # a clean copy of the tree
    shutil.copytree(REPO, src, ignore=shutil.ignore_patterns(
        ".git", "__pycache__", "*.egg-info", "build", ".pytest_cache", "results", "docs"))
    run = subprocess.run(_wheel_command(src, dist), capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    cwd = os.getcwd()
    try:
        os.chdir(src)
        sdist = build_meta.build_sdist(str(dist))
    finally:
        os.chdir(cwd)
    (wheel,) = [n for n in os.listdir(dist) if n.endswith(".whl")]
    with zipfile.ZipFile(dist / wheel) as z:
        in_wheel = {n: z.read(n) for n in z.namelist()}
    with tarfile.open(dist / sdist) as t:
        in_sdist = {m.name.split("/", 1)[1]: t.extractfile(m).read()
                    for m in t.getmembers() if m.isfile()}
    manifest = "pidio_jax/pretrained/manifest.json"
    assert json.loads(in_wheel[manifest]) == json.loads(in_sdist[manifest]) == {"models": MANIFEST}
    for name in NAMES:
        for files in (in_wheel, in_sdist):
            h = hashlib.sha256()
            for rel in MANIFEST[name]["files"]:
                data = files[f"pidio_jax/pretrained/{name}/{rel}"]
                h.update(f"{rel}\0{len(data)}\0".encode() + data)
            assert "sha256:" + h.hexdigest() == MANIFEST[name]["digest"]
