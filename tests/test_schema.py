"""The config schema (pidio_jax.schema): defaults, validation, the docs page's table."""

import importlib
import logging
import os
import re

import pytest

from experiments.configs import common
from pidio_jax import constants, schema, training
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


def _with_value(path, value):
    """The default config with the field at dotted ``path`` set to ``value`` (types ignored)."""
    c = _get_config()
    *parents, last = path.split(".")
    node = c
    for p in parents:
        node = node[p]
    with c.ignore_type():
        node[last] = value
    return c


@pytest.mark.parametrize("path,value,rule", BAD, ids=[f"{p}={v}" for p, v, _ in BAD])
def test_bad_value_is_one_config_error_naming_field_and_rule(path, value, rule):
    c = _with_value(path, value)
    with pytest.raises(ConfigError) as e:
        training.validate_config(c)  # the training entry point delegates to the schema
    msg = str(e.value)
    assert msg.startswith(f"config field {path}={value!r}: must be "), msg
    assert rule in msg, msg


@pytest.mark.parametrize("path,value", [("optim.b1", 0.0), ("optim.b2", 0.5),
                                        ("data.val_fraction", 0.5), ("data.size", 0.3),
                                        ("data.max_bridge_s", 0.0), ("init_from", "/w:best")])
def test_edge_values_are_accepted(path, value):
    c = _with_value(path, value)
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


# ------------------------------------------------------------------------------------- docs


def test_docs_page_holds_the_current_table():
    table = schema.markdown_table()
    for f in schema.FIELDS:
        assert re.search(rf"^\| `{re.escape(f.path)}` \|", table, re.M), f.path
    with open(os.path.join(REPO, "docs", "configuration.md")) as fh:
        page = fh.read()
    assert table in page, "docs/configuration.md: paste the output of schema.markdown_table()"
