"""The config schema (pidio_jax.schema): defaults, validation, the docs page's table."""

import importlib
import os
import re

import pytest

from experiments.configs import common
from pidio_jax import schema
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
    fields = schema.fields_of(schema.source_of(domain))
    assert set(leaves) - {f.path for f in fields} == set()
    required = {f.path for f in fields if not f.optional}
    assert required - set(leaves) == set()


#: The names of the package's sources and the prefix of the generated ones, any case.
SOURCE_NAMES = re.compile(r"oxiod|euroc|kitti|synthetic_|recordings", re.I)


def test_the_schema_names_no_source():
    """Everything the schema knows of a source it reads from the registry."""
    with open(os.path.join(REPO, "pidio_jax", "schema.py"), encoding="utf-8") as fh:
        text = fh.read()
    named = [f"schema.py:{i}: {line.strip()}" for i, line in enumerate(text.splitlines(), 1)
             if SOURCE_NAMES.search(line)]
    assert named == []
    assert SOURCE_NAMES.search("x = s.startswith('synthetic_')  # KITTI")  # the pattern bites


#: Every field with one default, written out by hand from the paper's protocol (Sec. IV-A) and
#: the project's documented defaults (docs/configuration.md), not read from the schema.
EXPECTED_DEFAULTS = {
    "seed": 0, "data.size": "full", "data.seed": 0, "data.intrinsics": "none",
    "data.sampling": "point", "data.val_fraction": 0.1, "data.gap_threshold": 0.1,
    "data.max_bridge_s": 0.2, "data.splits.val": (),
    "model.hidden": 128, "model.dropout": 0.25, "model.fc_features": (128,), "model.unroll": 1,
    "model.pi_layer": False,
    "optim.lr": 1e-3, "optim.schedule": "constant", "optim.warmup_steps": 0,
    "optim.clip_norm": 0.0, "optim.b1": 0.9, "optim.b2": 0.999, "optim.decay": 0.1,
    "optim.calib_lr": 1e-4, "optim.calib_weight_decay": 0.0, "optim.calib_rotation_weight": 0.0,
    "optim.calib_velocity_weight": 0.0, "optim.calib_sequence_biases": False,
    "optim.calib_optimizer": "adam", "optim.calib_gn_damping": 1e-4,
    "batch_size": 64, "eval_batch_size": 256, "num_epochs": 100, "early_stopping_patience": 0,
    "max_train_windows": -1, "max_val_windows": -1, "sigma_floor": 0.1, "log_every_steps": 50,
    "stop_after_steps": -1, "allow_config_change": False, "eval_checkpoint": "best",
    "init_from": "", "init_from_normalization": "source",
    "filter.preset": "mems", "filter.gyro_noise_density": None,
    "filter.acc_noise_density": None, "filter.gyro_bias_rw": None, "filter.acc_bias_rw": None,
    "filter.init_rot_sigma": None, "filter.init_tilt_sigma": None,
    "filter.init_vel_sigma": None, "filter.init_pos_sigma": None,
    "filter.init_gyro_bias_sigma": None, "filter.init_acc_bias_sigma": None,
    "model.uncertainty": "none", "loss": "geodesic", "nll_warmup_epochs": 0,
}


@pytest.mark.parametrize("domain", common.DOMAINS)
def test_the_configs_hold_the_documented_defaults(domain):
    leaves = _leaves(_get_config(domain).to_dict())
    fixed = {f.path for f in schema.FIELDS
             if f.default not in (schema.PER_SOURCE, schema.FROM_ARG)}
    assert fixed == set(EXPECTED_DEFAULTS)  # a new field is added here by hand
    assert {k: leaves[k] for k in EXPECTED_DEFAULTS} == EXPECTED_DEFAULTS


def test_splits_are_tuples():
    for domain in common.DOMAINS:
        s = _get_config(domain).data.splits
        assert all(isinstance(s[k], tuple) for k in ("train", "val", "test")), domain


# -------------------------------------------------------------------------------- validation


@pytest.mark.parametrize("domain", common.DOMAINS)
@pytest.mark.parametrize("arg", ["raw", "accurate,quick", "forster,main,e2e", "accurate,paper"])
def test_the_shipped_configs_validate(domain, arg):
    c = _get_config(domain, arg)
    if domain == "recordings":  # as data.resolve sets it from the recordings
        assert c.data.rate_hz == 0
        c.data.rate_hz = 100
    schema.validate(c)


BAD = [
    ("data.val_fraction", 1.5, "a number in (0, 1)"),
    ("data.val_fraction", 1.0, "a number in (0, 1)"),
    ("data.val_fraction", 0.0, "a number in (0, 1)"),
    ("optim.b1", 5.0, "a number in [0, 1)"),
    ("optim.b1", 1.0, "a number in [0, 1)"),
    ("optim.b2", -0.1, "a number in [0, 1)"),
    ("data.source", "nope", "a registered source (see Sources) or the module name of one"),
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
    ("model.uncertainty", "full", "one of ('none', 'diagonal')"),
    ("loss", "nll", "'nll' needs model.uncertainty='diagonal'"),
    ("loss", "mse", "one of ('geodesic', 'nll')"),
    ("nll_warmup_epochs", -1, "an integer >= 0"),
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
        schema.validate(c)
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


#: A source's own fields, bad values, the rules their messages give (written out by hand).
BAD_OWN = [
    ("oxiod", "align_vicon", "yes", "True or False"),
    ("recordings", "acc_scale", -1.0, "a finite number > 0"),
    ("recordings", "imu_from_truth", (0, 0, 0, 0, 1, 2, 3), "empty, or 7 finite numbers"),
    ("recordings", "imu_topic", 3, "a string"),
    ("recordings", "ros_distro", "noetic", "a ROS 2 distribution of rosbags' type stores"),
    ("recordings", "ros_distro", "Humble", "a ROS 2 distribution"),
    ("recordings", "ros_distro", "rolling", "a ROS 2 distribution"),
]


@pytest.mark.parametrize("domain,field,value,rule", BAD_OWN,
                         ids=[f"{d}.{f}={v}" for d, f, v, _ in BAD_OWN])
def test_a_source_s_own_field_is_checked_in_its_configs(domain, field, value, rule):
    c = _get_config(domain)
    c.data.rate_hz = 100 if domain == "recordings" else c.data.rate_hz
    with c.ignore_type():
        c.data[field] = value
    with pytest.raises(ConfigError) as e:
        schema.validate(c)
    msg = str(e.value)
    assert msg.startswith(f"config field data.{field}={value!r}: must be "), msg
    assert rule in msg, msg


@pytest.mark.parametrize("distro", ["humble", "foxy", "galactic", "iron", "jazzy"])
def test_the_ros_2_distributions_of_rosbags_are_accepted(distro):
    c = _get_config("recordings")
    c.data.rate_hz, c.data.ros_distro = 100, distro
    schema.validate(c)


def test_an_own_field_is_required_only_where_declared_so():
    c = _get_config("recordings")
    c.data.rate_hz = 100
    del c.data["acc_scale"]  # optional: the reader's default
    del c.data["ros_distro"]  # read as the value of configs saved before it
    schema.validate(c)
    assert schema.upgrade(c.to_dict())["data"]["ros_distro"] == "humble"


def test_older_configs_read_the_values_their_source_declares(monkeypatch):
    """A source's values for the shared fields and its own fields' ``since`` fill a config of
    that source saved before them; other sources' configs read the shared fields' values."""
    from pidio_jax import registry

    toy = registry.Source(
        "toy_since", "a toy", "handheld", None, lambda c: None, lambda d, ids: {},
        rate=registry.Rate.fixed(400), since={"data.max_bridge_s": 0.05},
        fields=(schema.Field("data.toy_gain", 2.0, "a number", schema.num_finite, "Gain.",
                             since=1.0),))
    monkeypatch.setitem(registry.REGISTRY, "toy_since", toy)
    old = {"mode": "raw", "data": {"source": "toy_since"}}
    assert schema.upgrade(old)["data"] == {
        "source": "toy_since", "rate_hz": 400, "intrinsics": "none", "sampling": "point",
        "max_bridge_s": 0.05, "toy_gain": 1.0}
    other = schema.upgrade({"mode": "raw", "data": {"source": "synthetic_handheld"}})["data"]
    assert (other["rate_hz"], other["max_bridge_s"], "toy_gain" in other) == (100, 0.2, False)
    assert schema.upgrade({"data": {"source": "euroc"}})["data"]["rate_hz"] == 200


def test_without_the_data_package_the_registry_says_so(monkeypatch):
    """Nothing registered and no finder: one error naming the import, not a config read without
    its source's values."""
    from pidio_jax import registry

    monkeypatch.setattr(registry, "REGISTRY", {})
    monkeypatch.setattr(registry, "FINDERS", [])
    with pytest.raises(RuntimeError, match="no data source is registered: import pidio_jax.data"):
        schema.upgrade({"data": {"source": "oxiod"}})


def test_a_process_that_imports_only_the_workdir_reads_a_source_s_older_values(tmp_path):
    """``workdir.load_config`` registers the sources itself: an OxIOD workdir saved before
    ``max_bridge_s`` reads the source's 0 in a process that imported nothing else."""
    import json
    import subprocess
    import sys

    saved = _get_config("oxiod").to_dict()
    del saved["data"]["max_bridge_s"]
    (tmp_path / "config.json").write_text(json.dumps(saved, default=list))
    code = ("import sys; from pidio_jax import workdir; "
            "print(workdir.load_config(sys.argv[1]).data.max_bridge_s)")
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path)], cwd=REPO, text=True,
                         capture_output=True, timeout=300, env={**os.environ, "PYTHONPATH": REPO})
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip() == "0.0"


def test_the_data_checks_run_once_per_block(monkeypatch):
    calls = []
    real = schema.check_rate
    monkeypatch.setattr(schema, "check_rate", lambda d: calls.append(1) or real(d))
    c = _get_config()
    c.data.rate_hz = 50  # a block no other test validated
    c.data.seed = 12345
    schema.validate(c)
    schema.check_data(c.data)  # as load_splits does
    assert calls == [1]


# ------------------------------------------------------------------------------------- docs


def test_docs_page_holds_the_current_table():
    table = schema.markdown_table()
    for f in schema.FIELDS:
        assert re.search(rf"^\| `{re.escape(f.path)}` \|", table, re.M), f.path
    with open(os.path.join(REPO, "docs", "configuration.md")) as fh:
        page = fh.read()
    assert table in page, "docs/configuration.md: paste the output of schema.markdown_table()"


def test_the_committed_results_configs_hold_every_field():
    from experiments import migrate_results

    assert migrate_results.stale(os.path.join(REPO, "results")) == []



def test_a_config_saved_before_the_covariance_head_reads_as_the_plain_model():
    saved = _get_config().to_dict()
    for path in ("loss", "nll_warmup_epochs"):
        del saved[path]
    del saved["model"]["uncertainty"]
    got = schema.upgrade(saved)
    assert (got["model"]["uncertainty"], got["loss"], got["nll_warmup_epochs"]) == (
        "none", "geodesic", 0)
    c = _with_value("model.uncertainty", "diagonal")
    c.loss, c.nll_warmup_epochs = "nll", 2
    schema.validate(c)
