"""pidio_jax.workdir: the configs of workdirs written before a field existed (read with the
schema's added fields, compared with the new config by ``plan_config``), and the training time
summed from ``metrics.jsonl``. The lock, the metric writer and the atomic writes are checked in
test_fileio.py and, inside runs, in test_training.py."""

import importlib
import json
import os

import ml_collections
import pytest

from pidio_jax import schema, workdir
from pidio_jax.data import config as data_config


def _get_config(domain="synthetic_driving", arg="accurate"):
    return importlib.import_module(f"experiments.configs.{domain}").get_config(arg)


# ------------------------------------------------------------------ configs of old workdirs


def _data_cfg(source, intrinsics="none"):
    c = data_config.get_data_config(source)
    c.cache_dir = ""
    c.intrinsics = intrinsics
    return c


def _workdir_with(tmp_path, saved: dict) -> str:
    wd = str(tmp_path / "wd")
    os.makedirs(wd)
    with open(os.path.join(wd, workdir.CONFIG_FILE), "w") as f:
        json.dump(saved, f)
    return wd


def _config(intrinsics="none", source="synthetic_driving"):
    c = ml_collections.ConfigDict()
    c.mode = "raw"
    c.early_stopping_patience = 0
    c.data = _data_cfg(source, intrinsics)
    return c


def test_old_workdir_without_intrinsics_resumes(tmp_path):
    saved = workdir.config_to_dict(_config())
    del saved["data"]["intrinsics"]
    del saved["early_stopping_patience"]
    wd = _workdir_with(tmp_path, saved)
    plan = workdir.plan_config(_config(), wd)
    assert not plan.changed
    assert "intrinsics" not in saved["data"]  # the saved dict is not modified
    with pytest.raises(workdir.ConfigMismatchError, match=r"data\.intrinsics: 'none' -> 'device'"):
        workdir.plan_config(_config("device"), wd)


def test_workdir_with_other_intrinsics_is_refused(tmp_path):
    wd = _workdir_with(tmp_path, workdir.config_to_dict(_config("device")))
    with pytest.raises(workdir.ConfigMismatchError, match=r"data\.intrinsics: 'device' -> 'none'"):
        workdir.plan_config(_config("none"), wd)
    assert not workdir.plan_config(_config("device"), wd).changed


def test_upgrade_dotted_paths_fill_both_sides(tmp_path):
    added = {**schema.ADDED_FIELDS, "data.x.y": 1, "optim.lr2": 0.5}
    d = {"mode": "raw", "data": {"source": "s"}}
    out = schema.upgrade(d, added)
    # a missing enclosing dict is not made up (the filter block excepted: a config saved
    # before it reads the block's defaults); the input is not modified
    names = [n for n, _ in schema.FILTER_FIELDS]
    assert out.pop("filter") == {"preset": "mems", **dict.fromkeys(names)}
    assert out == {"mode": "raw", "early_stopping_patience": 0, "init_from": "",
                   "init_from_normalization": "source", "loss": "geodesic",
                   "nll_warmup_epochs": 0,
                   "data": {"source": "s", "intrinsics": "none", "sampling": "point",
                            "rate_hz": 100, "max_bridge_s": 0.2}}
    assert d == {"mode": "raw", "data": {"source": "s"}}
    d = {"data": {"x": {}, "intrinsics": "device"}, "optim": {"lr2": 0.1}}
    out = schema.upgrade(d, added)
    assert out["data"]["x"] == {"y": 1} and out["data"]["intrinsics"] == "device"
    assert out["optim"]["lr2"] == 0.1
    assert d["data"]["x"] == {}
    assert workdir._with_added_fields(d) == schema.upgrade(d)
    # the new side is filled too: a new config without the field matches a saved default
    wd = _workdir_with(tmp_path, workdir.config_to_dict(_config()))
    new = _config()
    del new.data["intrinsics"]
    assert not workdir.plan_config(new, wd).changed


@pytest.mark.parametrize("source,before", [("oxiod", 0.0), ("synthetic_handheld", 0.2),
                                           ("euroc", 0.2)])
def test_old_workdirs_read_max_bridge_s(tmp_path, source, before):
    """OxIOD workdirs saved before bridging keep their windows (0: split at every dropout);
    elsewhere the field has no effect and an old workdir resumes with the new default."""
    saved = workdir.config_to_dict(_config(source=source))
    del saved["data"]["max_bridge_s"]
    assert schema.upgrade(saved)["data"]["max_bridge_s"] == before
    wd = _workdir_with(tmp_path, saved)
    assert workdir.load_config(wd).data.max_bridge_s == before
    if before == 0.2:
        assert not workdir.plan_config(_config(source=source), wd).changed
    else:
        with pytest.raises(workdir.ConfigMismatchError, match=r"max_bridge_s: 0\.0 -> 0\.2"):
            workdir.plan_config(_config(source=source), wd)


def test_old_workdir_reads_init_from_as_empty(tmp_path):
    saved = workdir.config_to_dict(_get_config())
    for k in ("init_from", "init_from_normalization"):
        del saved[k]
    wd = _workdir_with(tmp_path, saved)
    c = workdir.load_config(wd)
    assert (c.init_from, c.init_from_normalization) == ("", "source")
    assert not workdir.plan_config(_get_config(), wd).changed


def test_workdir_saved_with_split_lists_compares_equal(tmp_path):
    new = _get_config()
    saved = workdir.config_to_dict(new)
    assert saved["data"]["splits"]["test"] == ["drive_05", "drive_07", "drive_10"]
    wd = _workdir_with(tmp_path, saved)
    assert not workdir.plan_config(new, wd).changed
    other = _get_config()
    other.data.splits.test = ("drive_05",)
    with pytest.raises(workdir.ConfigMismatchError, match=r"splits\.test"):
        workdir.plan_config(other, wd)
    schema.validate(workdir.load_config(wd))  # lists read back validate


def _plan(tmp_path, saved: dict, new):
    wd = tmp_path / f"wd{len(os.listdir(tmp_path))}"
    wd.mkdir()
    (wd / workdir.CONFIG_FILE).write_text(json.dumps(saved))
    return workdir.plan_config(new, str(wd))


def _wd_config(source, rate=None):
    c = ml_collections.ConfigDict()
    c.mode = "raw"
    c.data = data_config.get_data_config(source)
    c.data.cache_dir = ""
    if rate is not None:
        c.data.rate_hz = rate
    return c


@pytest.mark.parametrize("source", ["synthetic_driving", "euroc"])
def test_workdir_saved_before_the_rate_option_resumes(tmp_path, source):
    old = workdir.config_to_dict(_wd_config(source))
    del old["data"]["rate_hz"]
    assert not _plan(tmp_path, old, _wd_config(source)).changed
    assert workdir.load_config(str(tmp_path / "wd0")).data.rate_hz == (200 if source == "euroc"
                                                                       else 100)
    if source.startswith("synthetic"):
        with pytest.raises(workdir.ConfigMismatchError, match=r"data\.rate_hz: 100 -> 20"):
            _plan(tmp_path, old, _wd_config(source, 20))


# ------------------------------------------------------------------------ training time


def test_training_time_sums_the_epochs_of_every_invocation(tmp_path):
    lines = [{"step": 2, "split": "train", "loss": 1.0},
             {"step": 4, "split": "epoch", "epoch": 0, "val_loss": 2.0, "epoch_time_s": 1.5},
             {"step": 8, "split": "epoch", "epoch": 1, "val_loss": 1.0, "epoch_time_s": 2.25}]
    with open(tmp_path / "metrics.jsonl", "w") as f:
        f.write("".join(json.dumps(r) + "\n" for r in lines))
    assert workdir.training_time(str(tmp_path)) == (3.75, 2)
    assert workdir.training_time(str(tmp_path / "none")) == (0.0, 0)
