"""The registry of data sources: the package's sources and their declarations, and the data
configs, the config checks and the split loading dispatch through its entries (a new entry is
enough for a new source)."""

import re
import sys

import numpy as np
import pytest

from pidio_jax import data, registry, schema
from pidio_jax.data import get_data_config, load_splits, sources
from pidio_jax.data.sensors import HANDHELD_NOISE
from pidio_jax.data.types import ImuSequence
from pidio_jax.errors import ConfigError, DataRootError

#: The package's sources, in order, written out by hand.
BUILTIN = ("synthetic_driving", "synthetic_handheld", "synthetic_aggressive", "kitti", "oxiod",
           "euroc", "recordings")


def test_the_package_registers_its_sources_in_order():
    assert data.SOURCES == BUILTIN
    assert sources.names()[:len(BUILTIN)] == BUILTIN
    assert sources.REGISTRY is registry.REGISTRY  # the schema reads the same entries
    for name in BUILTIN:
        s = sources.get(name)
        assert s.name == name and s.description and s.domain in schema.DATA_DOMAINS
        # the schema allows the generated-data options (intrinsics, sampling, a grid rate) on
        # the sources the registry says generate their data
        assert s.synthetic == name.startswith("synthetic_")
        assert (s.root_env is None) == s.synthetic and (s.root_what == "") == s.synthetic


#: Each source's rate rule as its files (or generator) have it: KITTI's OXTS and OxIOD's syn
#: files at 100 Hz, EuRoC's ADIS16448 at 200 Hz, the 1 kHz synthetic grid's divisors, and
#: the user's recordings measured.
RATES = {"synthetic_driving": ("grid", 100), "synthetic_handheld": ("grid", 100),
         "synthetic_aggressive": ("grid", 100), "kitti": ("fixed", 100),
         "oxiod": ("fixed", 100), "euroc": ("fixed", 200), "recordings": ("measured", 0)}


@pytest.mark.parametrize("name", BUILTIN)
def test_each_source_declares_its_rate_and_its_configs_take_it(name):
    s = sources.get(name)
    assert (s.rate.kind, s.rate.default) == RATES[name]
    if s.rate.kind == "grid":
        assert s.rate.options == (10, 20, 50, 100, 200, 250, 500, 1000)
    c = get_data_config(name)
    assert c.rate_hz == RATES[name][1]
    assert c.window == 2 * c.rate_hz and c.chunk == c.rate_hz // 10


def test_the_sources_own_fields_are_in_their_configs_only():
    own = {"oxiod": {"align_vicon": True},
           "recordings": {"imu_topic": "", "truth_topic": "", "use_receive_time": False,
                          "imu_from_truth": (), "truth_time_offset_s": 0.0, "acc_scale": 1.0,
                          "gyro_scale": 1.0, "ros_distro": "humble"}}
    every = set().union(*own.values())
    for name in BUILTIN:
        c = get_data_config(name)
        assert {k: c[k] for k in own.get(name, {})} == own.get(name, {})
        assert not (every - set(own.get(name, {}))) & set(c.keys()), name


@pytest.mark.parametrize("name", BUILTIN)
def test_data_config_is_the_entry_s(name, monkeypatch):
    s = sources.get(name)
    if s.root_env:
        monkeypatch.setenv(s.root_env, "/data/somewhere")
    c = get_data_config(name)
    assert c.source == name and c.domain == s.domain
    assert dict(c.noise) == s.noise.as_dict()
    assert c.root == ("/data/somewhere" if s.root_env else "")
    # oxiod: every recording found trains; recordings: chosen by name when the folder loads
    assert c.splits.train and c.splits.test or name in ("oxiod", "recordings")


def test_unknown_source_names_the_known_ones():
    with pytest.raises(ValueError, match=r"unknown data config 'bogus'; expected one of "
                       r"\('synthetic_driving',.*'euroc', 'recordings'.*\)"):
        sources.get("bogus")
    with pytest.raises(ValueError, match="unknown data config 'bogus'"):
        get_data_config("bogus")


def test_a_root_that_is_a_file_is_refused(tmp_path):
    """A dataset root must be a folder: a file of that name is the same error as a missing
    folder, naming the path and both ways to set it."""
    f = tmp_path / "euroc.zip"
    f.write_bytes(b"PK")
    with pytest.raises(DataRootError, match=r"euroc: the EuRoC root .*euroc\.zip' does not "
                       r"exist or is not a folder; set the environment variable EUROC_ROOT"):
        sources.check_root("euroc", str(f))
    assert sources.check_root("euroc", str(tmp_path)) == str(tmp_path)
    c = get_data_config("kitti")
    c.root = str(f)
    with pytest.raises(DataRootError, match="is not a folder"):
        load_splits(c)


def test_a_module_is_found_by_its_name(tmp_path, monkeypatch):
    """A module on the path that declares its SOURCE is found from the name alone; one that
    declares other names is one error naming them; its own import errors are not hidden."""
    monkeypatch.syspath_prepend(str(tmp_path))
    body = ("from pidio_jax.data.sensors import HANDHELD_NOISE\n"
            "from pidio_jax.registry import Source\n"
            "SOURCE = Source({name!r}, 'a found source', 'mav', HANDHELD_NOISE,\n"
            "                lambda c: None, lambda d, ids: {{}})\n")
    (tmp_path / "found_src_a.py").write_text(body.format(name="found_src_a"))
    (tmp_path / "found_src_b.py").write_text(body.format(name="other"))
    (tmp_path / "found_src_c.py").write_text("import no_such_dependency_xyz\n")
    for m in ("found_src_a", "found_src_b", "found_src_c"):
        monkeypatch.delitem(sys.modules, m, raising=False)
    monkeypatch.setattr(registry, "REGISTRY", dict(registry.REGISTRY))  # undone after
    monkeypatch.setattr(sources, "REGISTRY", registry.REGISTRY)
    s = schema.source_of("found_src_a")
    assert s is not None and (s.name, s.domain) == ("found_src_a", "mav")
    assert "found_src_a" in registry.names()
    with pytest.raises(ValueError, match=re.escape("module 'found_src_b' declares the sources "
                                                   "['other'], none named 'found_src_b'")):
        sources.find_module("found_src_b")
    with pytest.raises(ModuleNotFoundError, match="no_such_dependency_xyz"):
        sources.find_module("found_src_c")
    assert sources.find_module("no_such_module_xyz") is None
    assert sources.find_module("../etc") is None and sources.find_module("") is None
    with pytest.raises(ConfigError, match=r"data\.source='no_such_module_xyz'"):
        schema.check_rate({"source": "no_such_module_xyz", "rate_hz": 100})


def _toy_sequence(name: str, n: int = 3000) -> ImuSequence:
    t = np.arange(n) / 100.0
    rot = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    pos = np.stack([t, 0 * t, 0 * t], -1)
    return ImuSequence(name, t, np.zeros((n, 3)), np.tile([0.0, 0.0, 9.80665], (n, 1)), rot,
                       pos, np.tile([1.0, 0.0, 0.0], (n, 1)),
                       {"domain": "handheld", "rate_hz": 100.0, "source": "toy", "files": []})


def _toy_source(calls) -> sources.Source:
    def data_block(c):
        c.splits.train = ("a", "b")
        c.splits.test = ("c",)

    def load(data_cfg, ids):
        calls.append((data_cfg.root, {k: tuple(v) for k, v in ids.items()}))
        return {split: [_toy_sequence(i) for i in ids[split]] for split in ids}

    return sources.Source("toy", "a toy source", "handheld", HANDHELD_NOISE,
                          data_block, load, root_env="TOY_ROOT", root_what="toy root")


def test_a_new_entry_is_a_new_source(tmp_path, monkeypatch):
    """One entry in the registry and the data config, the root check and the split loading
    all go through it."""
    calls = []
    monkeypatch.setitem(sources.REGISTRY, "toy", _toy_source(calls))
    monkeypatch.setenv("TOY_ROOT", str(tmp_path))
    c = get_data_config("toy")
    assert (c.source, c.domain, c.root, c.splits.train, c.splits.test) == (
        "toy", "handheld", str(tmp_path), ("a", "b"), ("c",))
    assert c.window == 200 and c.chunk == 10  # the shared fields
    got = load_splits(c)
    assert calls == [(str(tmp_path), {"train": ("a", "b"), "test": ("c",), "val": ()})]
    assert [s.name for s in got["train"]] == ["a", "b"] and [s.name for s in got["test"]] == ["c"]
    assert [s.name for s in got["val"]] == ["a/val", "b/val"]  # 10 % tails
    c.root = str(tmp_path / "missing")
    with pytest.raises(DataRootError, match=r"toy: the toy root .*missing.* does not exist.*"
                       r"TOY_ROOT=/path"):
        load_splits(c)
