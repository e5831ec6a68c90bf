"""The cache files: keys that cover the code that computed them, orphan temporary files."""

import os
import shutil
import time

import numpy as np
import pytest

from pidio_jax import lie
from pidio_jax.data import _cache, synthetic, windows
from pidio_jax.data.types import ImuSequence

PKG = os.path.dirname(os.path.dirname(os.path.abspath(_cache.__file__)))


def _edit(path, old, new):
    with open(path) as f:
        text = f.read()
    assert old in text
    with open(path, "w") as f:
        f.write(text.replace(old, new, 1))


def test_code_digest_follows_the_code_not_its_documentation(tmp_path):
    root = str(tmp_path / "pidio_jax")
    shutil.copytree(PKG, root, ignore=shutil.ignore_patterns("__pycache__"))
    mods = windows.CODE_MODULES
    base = _cache.code_digest(mods, root=root)
    assert base == _cache.code_digest(mods) and len(base) == 16
    # comments and docstrings do not change what the code computes
    _edit(os.path.join(root, "data", "windows.py"), "def window_starts(", "# a comment\n"
          "def window_starts(")
    _edit(os.path.join(root, "data", "windows.py"), "First-sample indices", "First indices")
    _edit(os.path.join(root, "training.py"), "import", "import os as _unused\nimport")
    assert _cache.code_digest(mods, root=root) == base
    # a change to windows.py, or to a module it imports (lie), changes the digest
    for path, old, new in [
        (os.path.join(root, "data", "windows.py"), "return np.arange(0, n - window, stride",
         "return np.arange(0, n - window + 1, stride"),
        (os.path.join(root, "lie.py"), "def ", "_EXTRA = 1\n\n\ndef "),
    ]:
        _edit(path, old, new)
        changed = _cache.code_digest(mods, root=root)
        assert changed != base
        base = changed
    # synthetic's digest covers the generator, the motion designs, the sensor models and what
    # they import (lie, splits)
    assert set(synthetic.CODE_MODULES) == {"pidio_jax.data.synthetic", "pidio_jax.data.motion",
                                           "pidio_jax.data.sensors"}
    for path, old, new in [
        (os.path.join(root, "data", "splits.py"), '"05", "07", "10"', '"05", "07"'),
        (os.path.join(root, "data", "motion.py"), "a_lat_max = 2.4", "a_lat_max = 2.5"),
        (os.path.join(root, "data", "sensors.py"), "acc_bias_rw=3e-3", "acc_bias_rw=3e-4"),
    ]:
        s0 = _cache.code_digest(synthetic.CODE_MODULES, root=root)
        _edit(path, old, new)
        assert _cache.code_digest(synthetic.CODE_MODULES, root=root) != s0, path


def _sequences(n=450, count=2):
    rng = np.random.default_rng(3)
    out = []
    for i in range(count):
        rot = lie.so3_exp_f64(np.cumsum(rng.normal(scale=0.01, size=(n, 3)), 0))
        out.append(ImuSequence(
            name=f"s{i}", t=np.arange(n) * 0.01, gyro=rng.normal(size=(n, 3)),
            acc=rng.normal(size=(n, 3)) + [0, 0, 9.8], rot=rot,
            pos=np.cumsum(rng.normal(scale=0.01, size=(n, 3)), 0), vel=rng.normal(size=(n, 3)),
            meta={"domain": "driving", "rate_hz": 100.0}))
    return out


def _changed_code(module_file):
    """A _module_code that reports a changed body for one source file."""
    original = _cache._module_code

    def code(path):
        text, imports = original(path)
        if os.path.samefile(path, module_file):
            text += "Assign(targets=[Name(id='changed')], value=Constant(value=1))"
        return text, imports

    return code


@pytest.mark.slow  # over 2 CPU-s (the fast tier's budget)
def test_windows_cache_is_not_reused_after_a_change_to_windows_py(tmp_path, monkeypatch):
    seqs = _sequences()
    calls = []
    compute = windows._pi_features_blocks
    monkeypatch.setattr(windows, "_pi_features_blocks",
                        lambda *a: calls.append(1) or compute(*a))
    first = windows.make_windows(seqs, cache_dir=str(tmp_path))
    assert len(calls) == 2
    (name,) = os.listdir(tmp_path)
    assert name.startswith("windows_") and len(name) == len("windows_") + 16 + 4
    again = windows.make_windows(seqs, cache_dir=str(tmp_path))
    assert len(calls) == 2  # reused
    np.testing.assert_array_equal(again.pi_accurate, first.pi_accurate)
    monkeypatch.setattr(_cache, "_module_code", _changed_code(windows.__file__))
    rebuilt = windows.make_windows(seqs, cache_dir=str(tmp_path))
    assert len(calls) == 4  # the file written by the other code was not used
    assert os.listdir(tmp_path) == [name]  # rebuilt in place
    for k in ("pi_forster", "pi_accurate", "label_log", "label_pi"):
        np.testing.assert_array_equal(getattr(rebuilt, k), getattr(first, k))
    windows.make_windows(seqs, cache_dir=str(tmp_path))
    assert len(calls) == 4  # and the rebuilt file is used by that code


def test_synthetic_cache_is_not_reused_after_a_change_to_synthetic_py(tmp_path, monkeypatch):
    calls = []
    sim, layout = synthetic.simulate_sequence, synthetic.domain_layout
    monkeypatch.setattr(synthetic, "domain_layout", lambda d: layout(d)[:2])  # two flights
    monkeypatch.setattr(synthetic, "simulate_sequence",
                        lambda *a, **k: calls.append(1) or sim(*a, **k))
    kw = {"size": 0.001, "rate_hz": 20, "cache_dir": str(tmp_path)}
    ref = synthetic.generate_domain("aggressive", **kw)
    n = len(calls)
    synthetic.generate_domain("aggressive", **kw)
    assert len(calls) == n == 2
    monkeypatch.setattr(_cache, "_module_code", _changed_code(synthetic.__file__))
    again = synthetic.generate_domain("aggressive", **kw)
    assert len(calls) == 2 * n and len(os.listdir(tmp_path)) == 1
    for s, r in zip(again, ref, strict=True):
        np.testing.assert_array_equal(s.acc, r.acc)


def test_orphan_temporary_files_over_a_day_old_are_removed(tmp_path):
    old = time.time() - _cache.ORPHAN_AGE_S - 60
    paths = {n: str(tmp_path / n) for n in (".tmp_killed.npz", ".tmp_writing.npz",
                                            "windows_0123456789abcdef.npz", ".tmp_notes.txt")}
    for p in paths.values():
        with open(p, "wb") as f:
            f.write(b"x")
        os.utime(p, (old, old))
    fresh = time.time() - _cache.ORPHAN_AGE_S + 600  # under a day: a writer may still run
    os.utime(paths[".tmp_writing.npz"], (fresh, fresh))
    windows.make_windows(_sequences(), cache_dir=str(tmp_path))  # the cache: load, then save
    left = set(os.listdir(tmp_path))
    assert ".tmp_killed.npz" not in left
    assert {".tmp_writing.npz", "windows_0123456789abcdef.npz", ".tmp_notes.txt"} <= left
    assert _cache.remove_orphans(str(tmp_path), max_age_s=0.0) == [paths[".tmp_writing.npz"]]
    assert _cache.remove_orphans(str(tmp_path / "missing")) == []


def test_load_removes_orphans_too(tmp_path):
    p = str(tmp_path / ".tmp_x.npz")
    open(p, "wb").close()
    os.utime(p, (1.0, 1.0))
    assert _cache.load_npz_checked(str(tmp_path / "a.npz"), "k", ()) is None
    assert not os.path.exists(p)


@pytest.mark.parametrize("name", ["windows", "synthetic"])
def test_stamped_key_depends_on_version_and_code(monkeypatch, name):
    from pidio_jax import version

    mods = {"windows": windows.CODE_MODULES, "synthetic": synthetic.CODE_MODULES}[name]
    k = _cache.stamped_key("abc", mods)
    assert k == _cache.stamped_key("abc", mods) and k != _cache.stamped_key("abd", mods)
    monkeypatch.setattr(version, "__version__", "9.9.9")
    assert _cache.stamped_key("abc", mods) != k
