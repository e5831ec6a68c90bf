"""The config schema (pidio_jax.schema): defaults, validation, reading old workdirs' configs."""

import importlib
import json
import logging
import os
import re

import ml_collections
import pytest

from experiments.configs import common
from pidio_jax import constants, schema, training, workdir
from pidio_jax.data import config as data_config
from pidio_jax.errors import ConfigError

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _get_config(domain="synthetic_driving", arg="accurate"):
    return importlib.import_module(f"experiments.configs.{domain}").get_config(arg)


def _leaves(d, prefix=""):
    out = {}
    for k, v in d.items():
        if isinstance(v, dict) and k != "noise":
            out.update(_leaves(v, f"{prefix}{k}."))
        else:
            out[prefix + k] = v
    return out


# ---------------------------------------------------------------------------------- defaults


@pytest.mark.parametrize("domain", common.DOMAINS)
def test_every_config_leaf_is_declared_and_every_field_exists(domain):
    leaves = _leaves(_get_config(domain).to_dict())
    assert set(leaves) - set(schema.BY_PATH) == set()
    required = {f.path for f in schema.FIELDS if not f.optional}
    assert required - set(leaves) == set()


def test_declared_defaults_are_the_config_defaults():
    leaves = _leaves(_get_config("synthetic_handheld").to_dict())
    for f in schema.FIELDS:
        if f.default not in (schema.PER_SOURCE, schema.FROM_ARG):
            assert leaves[f.path] == f.default, f.path
    # hand-written: the paper's protocol (Sec. IV-A) and the project's documented defaults
    expected = {"model.hidden": 128, "model.dropout": 0.25, "model.fc_features": (128,),
                "optim.lr": 1e-3, "optim.b1": 0.9, "optim.b2": 0.999, "batch_size": 64,
                "num_epochs": 100, "sigma_floor": 0.1, "data.val_fraction": 0.1,
                "optim.calib_lr": 1e-4, "data.max_bridge_s": 0.2, "init_from": "",
                "init_from_normalization": "source", "data.splits.val": ()}
    assert {k: leaves[k] for k in expected} == expected


def test_splits_are_tuples():
    for domain in common.DOMAINS:
        s = _get_config(domain).data.splits
        assert all(isinstance(s[k], tuple) for k in ("train", "val", "test")), domain


def test_calib_constants_are_deprecated_aliases():
    with pytest.warns(DeprecationWarning, match="pidio_jax.schema.CALIB_LR"):
        assert constants.CALIB_LR == schema.CALIB_LR == 1e-4
    with pytest.raises(AttributeError):
        constants.NOT_A_CONSTANT  # noqa: B018


# -------------------------------------------------------------------------------- validation


@pytest.mark.parametrize("domain", common.DOMAINS)
@pytest.mark.parametrize("arg", ["raw", "accurate,quick", "forster,main,e2e", "accurate,paper"])
def test_the_shipped_configs_validate(domain, arg):
    schema.validate(_get_config(domain, arg))


BAD = [
    ("data.val_fraction", 1.5, "a number in (0, 1)"),
    ("data.val_fraction", 1.0, "a number in (0, 1)"),
    ("data.val_fraction", 0.0, "a number in (0, 1)"),
    ("optim.b1", 5.0, "a number in [0, 1)"),
    ("optim.b1", 1.0, "a number in [0, 1)"),
    ("optim.b2", -0.1, "a number in [0, 1)"),
    ("data.source", "nope", "one of ('synthetic_driving'"),
    ("data.size", "huge", "one of ('full', 'medium', 'small') or a number > 0"),
    ("data.size", -1.0, "one of ('full', 'medium', 'small') or a number > 0"),
    ("data.seed", -1, "an integer >= 0"),
    ("data.max_bridge_s", -0.1, "a finite number >= 0"),
    ("data.gap_threshold", 0.0, "a finite number > 0"),
    ("data.domain", "water", "one of ('driving'"),
    ("init_from_normalization", "both", "one of ('source', 'data')"),
    ("init_from", 3, "a string"),
    ("allow_config_change", 1, "True or False"),
    ("data.splits.test", "drive_05", "a list or tuple of sequence ids"),
]


@pytest.mark.parametrize("path,value,rule", BAD, ids=[f"{p}={v}" for p, v, _ in BAD])
def test_bad_value_is_one_config_error_naming_field_and_rule(path, value, rule):
    c = _get_config()
    *parents, last = path.split(".")
    node = c
    for p in parents:
        node = node[p]
    with c.ignore_type():
        node[last] = value
    with pytest.raises(ConfigError) as e:
        training.validate_config(c)  # the training entry point delegates to the schema
    msg = str(e.value)
    assert msg.startswith(f"config field {path}={value!r}: must be "), msg
    assert rule in msg, msg


@pytest.mark.parametrize("path,value", [("optim.b1", 0.0), ("optim.b2", 0.5),
                                        ("data.val_fraction", 0.5), ("data.size", 0.3),
                                        ("data.max_bridge_s", 0.0), ("init_from", "/w:best")])
def test_edge_values_are_accepted(path, value):
    c = _get_config()
    *parents, last = path.split(".")
    node = c
    for p in parents:
        node = node[p]
    with c.ignore_type():
        node[last] = value
    schema.validate(c)


def test_missing_field_is_named():
    c = _get_config()
    del c.optim["b1"]
    with pytest.raises(ConfigError, match=r"config field 'optim\.b1' is missing"):
        schema.validate(c)
    c = _get_config()
    del c["init_from"]  # a field with a value for old configs may be absent
    schema.validate(c)


def test_the_data_checks_run_once_per_block(monkeypatch):
    calls = []
    real = data_config.check_rate
    monkeypatch.setattr(data_config, "check_rate", lambda d: calls.append(1) or real(d))
    c = _get_config()
    c.data.rate_hz = 50  # a block no other test validated
    c.data.seed = 12345
    schema.validate(c)
    schema.check_data(c.data)  # as load_splits does
    assert calls == [1]


def test_window_counts(caplog):
    c = _get_config()
    with pytest.raises(ConfigError, match=r"config field data\.val_fraction=0\.1: must leave"):
        schema.check_window_counts(c, 100, 0)
    with caplog.at_level(logging.WARNING, logger="pidio_jax.schema"):
        schema.check_window_counts(c, 10, 5)
    assert [r.getMessage() for r in caplog.records] == [
        "config field batch_size=64 is larger than the 10 training windows; each batch holds "
        "all of them"]
    caplog.clear()
    schema.check_window_counts(c, 64, 1)
    assert not caplog.records


def test_a_val_fraction_that_leaves_no_window_is_named_where_the_split_is_made(tmp_path):
    c = data_config.get_data_config("synthetic_driving")
    with c.ignore_type():
        c.size, c.cache_dir = 0.001, ""  # 12 s sequences: a 0.01 tail is 12 samples < 201
    c.val_fraction = 0.01
    with pytest.raises(ConfigError, match=r"config field data\.val_fraction=0\.01: must leave"):
        data_config.load_splits(c)


# ---------------------------------------------------------------------- configs of old workdirs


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
    # a missing enclosing dict is not made up; the input is not modified
    assert out == {"mode": "raw", "early_stopping_patience": 0, "init_from": "",
                   "init_from_normalization": "source",
                   "data": {"source": "s", "intrinsics": "none", "sampling": "point",
                            "rate_hz": 100, "max_bridge_s": 0.2}}
    assert d == {"mode": "raw", "data": {"source": "s"}}
    d = {"data": {"x": {}, "intrinsics": "device"}, "optim": {"lr2": 0.1}}
    out = schema.upgrade(d, added)
    assert out["data"]["x"] == {"y": 1} and out["data"]["intrinsics"] == "device"
    assert out["optim"]["lr2"] == 0.1
    assert d["data"]["x"] == {}
    assert workdir._with_added_fields(d) == schema.upgrade(d)
    assert workdir.ADDED_FIELDS is schema.ADDED_FIELDS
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


# ------------------------------------------------------------------------------------- docs


def test_docs_page_holds_the_current_table():
    table = schema.markdown_table()
    for f in schema.FIELDS:
        assert re.search(rf"^\| `{re.escape(f.path)}` \|", table, re.M), f.path
    with open(os.path.join(REPO, "docs", "configuration.md")) as fh:
        page = fh.read()
    assert table in page, "docs/configuration.md: paste the output of schema.markdown_table()"
