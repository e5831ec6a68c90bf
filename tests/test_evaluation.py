"""experiments.evaluate / pidio_jax.evaluation writes every promised file."""

import json
import os

from pidio_jax import evaluation, training
from tests.test_training import tiny_config


def test_evaluate_writes_all_files(tmp_path):
    workdir = str(tmp_path / "run")
    cfg = tiny_config("raw", cache_dir=str(tmp_path / "cache"))
    cfg.num_epochs = 1
    training.train_and_evaluate(cfg, workdir)
    results = evaluation.evaluate(workdir)
    names = ["drive_05", "drive_07", "drive_10"]
    assert sorted(results["sequences"]) == names
    for n in names:
        for kind in ("pred", "gt"):
            path = os.path.join(workdir, "trajectories", f"{n}_{kind}.txt")
            rows = [line.split() for line in open(path)]
            assert rows and all(len(r) == 12 for r in rows)
        assert os.path.getsize(os.path.join(workdir, "plots", f"trajectory_{n}.png")) > 0
    assert os.path.getsize(os.path.join(workdir, "plots", "segment_errors.png")) > 0
    loaded = json.load(open(os.path.join(workdir, "results.json")))
    assert set(loaded) >= {"sequences", "average"}
    assert set(loaded["average"]) == {"t_rel", "r_rel"}
    md = open(os.path.join(workdir, "results.md")).read()
    assert "average" in md and "drive_07" in md
    for f in results["files"]:
        assert os.path.exists(f), f
