"""The defects of real KITTI and OxIOD files, reproduced on fixtures in the exact formats."""

import os
import warnings

import numpy as np
import pytest

from experiments.benchmark_readers import GAPS_0027, kitti_defect_times, write_kitti_extract
from pidio_jax.data import DataFormatError, readers


def _messages(w):
    return [str(x.message) for x in w]


def _reference_parts(times, gap=0.1):
    """Plain loop: keep a sample iff later than the latest kept one, then split at gaps."""
    kept, latest = [], -np.inf
    for i, t in enumerate(times):
        if t > latest:
            kept.append(i)
            latest = t
    parts, cur = [], [kept[0]]
    for a, b in zip(kept[:-1], kept[1:], strict=True):
        if times[b] - times[a] > gap:
            parts.append(cur)
            cur = []
        cur.append(b)
    parts.append(cur)
    return kept, parts


# --------------------------------------------------------------------------------------------
# KITTI: timestamps going backwards (the measured defects of drives 0027 and 0042)


@pytest.mark.parametrize(
    "seq, drive, n, backward, gaps",
    [("00", "0027", 1200, 5, GAPS_0027), ("01", "0042", 400, 1, ())],
)
def test_kitti_backward_timestamps_dropped_then_split(tmp_path, seq, drive, n, backward, gaps):
    times, b_at, g_at = kitti_defect_times(n, backward, gaps)
    assert np.count_nonzero(np.diff(times) < 0) == backward
    assert np.count_nonzero(np.diff(times) > 0.1) == len(gaps)
    if gaps:
        assert np.isclose(np.diff(times).max(), 1.92)
    write_kitti_extract(str(tmp_path), "2011_10_03", drive, times)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        seqs = readers.load_kitti_odometry_sequence(str(tmp_path), seq)
    kept, parts = _reference_parts(times)
    dropped = n - len(kept)
    assert dropped == 6 * backward  # -50 ms: the sample 50 ms back up to the latest kept time
    msgs = _messages(w)
    drop_msg = [m for m in msgs if "dropped" in m]
    assert len(drop_msg) == 1
    assert f"timestamps.txt, line {b_at[0] + 1}: {dropped} sample(s) dropped" in drop_msg[0]
    assert f"{backward} backward step(s)" in drop_msg[0]
    assert [len(s) for s in seqs] == [len(p) for p in parts]
    assert len(seqs) == len(gaps) + 1
    for s, p in zip(seqs, parts, strict=True):
        np.testing.assert_allclose(s.t, times[p], atol=2e-6)
        assert np.all(np.diff(s.t) > 0) and np.all(np.diff(s.t) <= 0.1)
        assert s.meta["first_line"] == p[0] + 1
    if gaps:
        assert any(f"{len(gaps)} timestamp gap(s) over 0.1 s" in m for m in msgs)


def test_kitti_duplicate_is_dropped_with_line(tmp_path):
    times = np.arange(30) * 0.01
    times = np.insert(times, 10, times[9])  # a duplicate at line 11
    drive = write_kitti_extract(str(tmp_path), "2011_09_30", "0018", times)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        (s,) = readers.read_kitti_raw_drive(drive)
    assert len(s) == 30
    assert any("line 11: 1 sample(s) dropped" in m and "1 duplicate" in m for m in _messages(w))


# --------------------------------------------------------------------------------------------
# KITTI: the 10 Hz sync release where the 100 Hz extract is expected


def _make_sync_drive(root, date, drive, n=30):
    """A synced drive: the extract's format at 10 Hz, in ``<date>_drive_<NNNN>_sync``."""
    ext = write_kitti_extract(root, date, drive, np.arange(n) * 0.1)
    sync = ext[: -len("_extract")] + "_sync"
    os.rename(ext, sync)
    return sync, ext


def test_kitti_sync_only_says_pi_needs_the_extract(tmp_path):
    sync, ext = _make_sync_drive(str(tmp_path), "2011_09_30", "0018")
    with pytest.raises(DataFormatError) as e:
        readers.load_kitti_odometry_sequence(str(tmp_path), "05")
    text = str(e.value)
    assert text.startswith(ext + ": ") and "PI features need the 100 Hz" in text
    assert sync in text and "2011_09_30_drive_0018_extract.zip" in text
    # reading the sync folder directly says the same, naming the folder expected
    with pytest.raises(DataFormatError) as e:
        readers.read_kitti_raw_drive(sync)
    assert "10 Hz synced" in str(e.value) and "PI features need the 100 Hz" in str(e.value)
    assert f"expected the folder {ext}" in str(e.value)
    # a 10 Hz drive under an extract name is caught by its timestamps
    renamed = str(tmp_path / "other" / "x_extract")
    os.makedirs(os.path.dirname(renamed))
    os.rename(sync, renamed)
    with pytest.raises(DataFormatError, match=r"median timestamp step 0\.100 s.*100 Hz"):
        readers.read_kitti_raw_drive(renamed)


def test_kitti_missing_extract_names_the_folder(tmp_path):
    with pytest.raises(DataFormatError) as e:
        readers.load_kitti_odometry_sequence(str(tmp_path), "00")
    assert str(e.value).startswith(
        os.path.join(str(tmp_path), "2011_10_03", "2011_10_03_drive_0027_extract") + ": ")
