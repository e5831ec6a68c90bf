"""The registry of data sources: its names are the schema's, and the data configs and the split
loading dispatch through its entries (a new entry is enough for a new source)."""

import numpy as np
import pytest

from pidio_jax import schema
from pidio_jax.data import get_data_config, load_splits, sources
from pidio_jax.data.sensors import HANDHELD_NOISE
from pidio_jax.data.types import ImuSequence
from pidio_jax.errors import DataRootError


def test_registry_names_are_the_schema_sources():
    assert sources.names() == schema.SOURCES
    assert tuple(sources.REGISTRY) == schema.SOURCES
    for name, s in sources.REGISTRY.items():
        assert s.name == name and s.description and s.domain in schema.DATA_DOMAINS
        # the schema allows the synthetic-only options (intrinsics, sampling, any rate) on the
        # sources named synthetic_*; the registry says which sources generate their data
        assert s.synthetic == name.startswith("synthetic_")
        assert (s.root_env is None) == s.synthetic and (s.root_what == "") == s.synthetic


@pytest.mark.parametrize("name", schema.SOURCES)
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
                       r"\('synthetic_driving',.*'euroc', 'recordings'\)"):
        sources.get("bogus")
    with pytest.raises(ValueError, match="unknown data config 'bogus'"):
        get_data_config("bogus")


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
    """One entry in the registry (and its name in the schema) and the data config, the root
    check and the split loading all go through it."""
    calls = []
    monkeypatch.setitem(sources.REGISTRY, "toy", _toy_source(calls))
    monkeypatch.setattr(schema, "SOURCES", (*schema.SOURCES, "toy"))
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
