"""Reader of EuRoC MAV and other datasets in the ASL layout (``<seq>/mav0/imu0/data.csv`` and
``<seq>/mav0/state_groundtruth_estimate0/data.csv``), the truth interpolated to the IMU instants.

Every format problem raises :class:`~pidio_jax.data.types.DataFormatError` naming the file and
(where one applies) the 1-based line (:func:`parse_asl_csv`, the physical bounds of
:mod:`pidio_jax.data.parsing`, ground-truth timestamps that do not increase or leave a gap, an
unnormalisable quaternion); IMU timestamps that go backwards or repeat are dropped with a
warning. See ``docs/datasets_defects.md``.
"""

from __future__ import annotations

import dataclasses
import glob
import math
import os
import warnings

import numpy as np

from pidio_jax import lie
from pidio_jax.constants import UNITS
from pidio_jax.data.parsing import (
    MAX_ACC,
    MAX_GYRO,
    MAX_POSITION,
    MIN_QUAT_NORM,
    RowBuffer,
    check_bounds,
    check_times,
    count_lines,
    is_float,
    iter_lines,
    monotonic_keep,
)
from pidio_jax.data.sensors import HANDHELD_NOISE
from pidio_jax.data.splits import EUROC_SEQUENCES, EUROC_TEST
from pidio_jax.data.types import DataFormatError, ImuSequence
from pidio_jax.registry import Rate, Source

#: The columns of an ASL ``imu0/data.csv`` and of ``state_groundtruth_estimate0/data.csv``.
EUROC_IMU_FIELDS = ("timestamp", "w_RS_S_x", "w_RS_S_y", "w_RS_S_z", "a_RS_S_x", "a_RS_S_y",
                    "a_RS_S_z")
EUROC_GT_FIELDS = ("timestamp", "p_RS_R_x", "p_RS_R_y", "p_RS_R_z", "q_RS_w", "q_RS_x",
                   "q_RS_y", "q_RS_z", "v_RS_R_x", "v_RS_R_y", "v_RS_R_z", "b_w_RS_S_x",
                   "b_w_RS_S_y", "b_w_RS_S_z", "b_a_RS_S_x", "b_a_RS_S_y", "b_a_RS_S_z")
#: Largest ground-truth step (s) the EuRoC reader interpolates across (the truth is 200 Hz).
EUROC_MAX_TRUTH_GAP = 0.05


def parse_asl_csv(path: str, names: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray, int]:
    """Parse an ASL ``data.csv``: ``#``-comment header line(s), then comma-separated rows whose
    first value is an integer nanosecond timestamp; read one line at a time
    (:func:`iter_lines`: bounded line length and file size).

    Args:
      path: file path.
      names: the column names (their number is the required column count; used in messages).

    Returns:
      (timestamps (N,) int64 ns, values (N, len(names) - 1) float64, header line count); data
      row i is line ``i + header + 1`` of the file.

    Raises:
      DataFormatError: naming the file and 1-based line for a wrong column count (a short
        last line without a final newline is reported as truncated), a timestamp that is not an
        integer, a non-number, NaN or inf, a line over :data:`MAX_LINE_CHARS`, a file over
        :data:`MAX_FILE_BYTES`; or an empty file.
    """
    ncols = len(names)
    cap = count_lines(path)  # sized once: bounded memory
    ts, vals = RowBuffer(1, np.int64, capacity=cap), RowBuffer(ncols - 1, capacity=cap)
    head = 0
    blank = None  # first of the blank lines since the last data row (fine only at the end)
    for ln, line, newline in iter_lines(path):
        if not vals.n and (line.lstrip().startswith("#") or not line.strip()):
            head += 1
            continue
        if not line.strip():
            blank = ln if blank is None else blank
            continue
        if blank is not None:
            raise DataFormatError(path, blank, f"expected {ncols} values, found 1")
        parts = [p.strip() for p in line.strip().split(",")]
        if len(parts) != ncols:
            if not newline and len(parts) < ncols:
                raise DataFormatError(path, ln, f"truncated last line: {len(parts)} of {ncols} "
                                      "values")
            raise DataFormatError(path, ln, f"expected {ncols} values, found {len(parts)}")
        try:
            stamp = int(parts[0])
        except ValueError:
            raise DataFormatError(
                path, ln, f"timestamp {parts[0]!r} is not an integer (nanoseconds)") from None
        if not -(2**63) <= stamp < 2**63:
            raise DataFormatError(path, ln, f"timestamp {parts[0]!r} does not fit 64 bits")
        try:
            v = [float(p) for p in parts[1:]]
        except ValueError:
            bad = next(p for p in parts[1:] if not is_float(p))
            raise DataFormatError(path, ln, f"not a number: {bad!r}") from None
        if not all(math.isfinite(x) for x in v):
            j = next(j for j, x in enumerate(v) if not math.isfinite(x))
            raise DataFormatError(path, ln, f"NaN or infinite value {v[j]!r} in column {j + 2} "
                                  f"({names[j + 1]})")
        ts.append(stamp)
        vals.append(v)
    if not vals.n:
        raise DataFormatError(path, None, "no data rows")
    return ts.array(copy=False)[:, 0], vals.array(copy=False), head


def check_euroc_bounds(imu_path, imu, head, gt_path, gt, ghead, scales=(1.0, 1.0)) -> None:
    """Physical bounds (:func:`check_bounds`) of the EuRoC IMU rates and accelerations (times
    their unit factors ``scales``, gyro and acc) and the ground-truth positions."""
    kw = {"column_offset": 1}
    check_bounds(imu_path, imu, range(0, 3), MAX_GYRO, EUROC_IMU_FIELDS, unit="rad/s",
                 first_line=head + 1, scale=scales[0], **kw)
    check_bounds(imu_path, imu, range(3, 6), MAX_ACC, EUROC_IMU_FIELDS, unit="m/s^2",
                 first_line=head + 1, scale=scales[1], **kw)
    check_bounds(gt_path, gt, range(0, 3), MAX_POSITION, EUROC_GT_FIELDS, unit="m", norm=True,
                 first_line=ghead + 1, **kw)


@dataclasses.dataclass(frozen=True)
class AslTables:
    """The IMU and truth tables of an ASL folder, as :func:`read_asl_tables` checked them.

    Attributes:
      imu_t_ns: (N,) int64 IMU timestamps, ns, as written.
      imu: (N, 6) float64 ``w_RS_S`` (rad/s) and ``a_RS_S`` (m/s^2).
      keep: (N,) bool, the samples later than every earlier kept one.
      imu_path, imu_head: the IMU file and its header line count (row i is line
        ``i + imu_head + 1``).
      truth_t_ns: (M,) int64 increasing truth timestamps, ns (None without truth).
      truth: (M, 16) float64 ``p_RS_R, q_RS (w x y z), v_RS_R, b_w_RS_S, b_a_RS_S`` (None).
      truth_path, truth_head: the truth file and its header line count.
    """

    imu_t_ns: np.ndarray
    imu: np.ndarray
    keep: np.ndarray
    imu_path: str
    imu_head: int
    truth_t_ns: np.ndarray | None
    truth: np.ndarray | None
    truth_path: str
    truth_head: int


def read_asl_tables(seq_dir: str, *, truth: bool = True, max_truth_gap_s: float | None = None,
                    scales=(1.0, 1.0)) -> AslTables:
    """Reads and checks ``<seq_dir>/mav0/imu0/data.csv`` and (``truth``)
    ``<seq_dir>/mav0/state_groundtruth_estimate0/data.csv``: the rows (:func:`parse_asl_csv`),
    the physical bounds, the IMU timestamps (those not later than the latest kept one are
    dropped by :attr:`AslTables.keep`, with a warning naming the file, first line and count),
    the truth's timestamps (increasing; steps over ``max_truth_gap_s`` s are an error unless it
    is None) and quaternions (norm at least :data:`MIN_QUAT_NORM`). ``scales`` (gyro, acc):
    the IMU table's unit factors, for its bounds.

    Raises:
      DataFormatError: naming the file and line of the first problem.
    """
    imu_path = os.path.join(seq_dir, "mav0", "imu0", "data.csv")
    gt_path = os.path.join(seq_dir, "mav0", "state_groundtruth_estimate0", "data.csv")
    ts, imu, head = parse_asl_csv(imu_path, EUROC_IMU_FIELDS)
    tg = gt = None
    ghead = 0
    if truth:
        tg, gt, ghead = parse_asl_csv(gt_path, EUROC_GT_FIELDS)
        check_euroc_bounds(imu_path, imu, head, gt_path, gt, ghead, scales)
    else:
        for cols, limit, unit, scale in ((range(0, 3), MAX_GYRO, "rad/s", scales[0]),
                                         (range(3, 6), MAX_ACC, "m/s^2", scales[1])):
            check_bounds(imu_path, imu, cols, limit, EUROC_IMU_FIELDS, unit=unit,
                         column_offset=1, first_line=head + 1, scale=scale)
    check_times(imu_path, ts * 1e-9, numbers=np.arange(ts.size) + head + 1,
                name="timestamp")
    if truth:
        check_times(gt_path, tg * 1e-9, numbers=np.arange(tg.size) + ghead + 1,
                    name="timestamp")
    keep = monotonic_keep(ts)
    if not keep.all():
        first = int(np.nonzero(~keep)[0][0])
        warnings.warn(
            f"{imu_path}, line {first + head + 1}: {int((~keep).sum())} sample(s) dropped whose "
            "timestamp is not later than the latest kept one",
            stacklevel=3,
        )
    if truth:
        _check_truth(gt_path, tg, gt, ghead, max_truth_gap_s)
    return AslTables(ts, imu, keep, imu_path, head, tg, gt, gt_path, ghead)


def _check_truth(gt_path, tg, gt, ghead, max_gap_s) -> None:
    dg = np.diff(tg)
    if (dg <= 0).any():
        i = int(np.nonzero(dg <= 0)[0][0]) + 1
        raise DataFormatError(gt_path, i + ghead + 1,
                              f"timestamp {tg[i]} is not later than the previous {tg[i - 1]}")
    if max_gap_s is not None and (dg > max_gap_s * 1e9).any():
        i = int(np.nonzero(dg > max_gap_s * 1e9)[0][0])
        raise DataFormatError(
            gt_path, i + ghead + 2,
            f"ground-truth gap of {dg[i] * 1e-9:.3f} s before this line (over "
            f"{max_gap_s} s); interpolating across it would invent poses")
    qn = np.linalg.norm(gt[:, 3:7], axis=-1)
    if (qn < MIN_QUAT_NORM).any():
        i = int(np.nonzero(qn < MIN_QUAT_NORM)[0][0])
        raise DataFormatError(gt_path, i + ghead + 1,
                              f"quaternion q_RS (w x y z) {tuple(gt[i, 3:7].tolist())} has norm "
                              f"{qn[i]:.3g} and cannot be normalised")


def read_euroc_sequence(seq_dir: str, *, name: str | None = None) -> ImuSequence:
    """Read one EuRoC MAV sequence in the ASL format, truth interpolated to the IMU instants.

    Layout: ``<seq_dir>/mav0/imu0/data.csv`` (header line, then ``timestamp [ns], w_RS_S_x
    w_RS_S_y w_RS_S_z [rad/s], a_RS_S_x a_RS_S_y a_RS_S_z [m/s^2]`` at 200 Hz) and
    ``<seq_dir>/mav0/state_groundtruth_estimate0/data.csv`` (``timestamp [ns], p_RS_R xyz [m],
    q_RS w x y z, v_RS_R xyz [m/s], b_w_RS_S xyz [rad/s], b_a_RS_S xyz [m/s^2]``); S is the IMU
    (body) frame, R the gravity-aligned world frame (z up).

    IMU timestamps that are not later than the latest kept one are dropped (warning naming the
    file, first line and count). IMU samples outside the ground-truth time span are dropped
    (``meta["dropped_outside_truth"]`` = (before, after)); inside it the truth is interpolated
    to each IMU timestamp: linearly for position, velocity and biases, by slerp
    (``R_j Exp(u Log(R_j^T R_{j+1}))``) for the rotation.

    Returns:
      ImuSequence with t (N,) s from the first kept IMU sample (``meta["t0_ns"]`` its
      timestamp), gyro (N, 3) rad/s, acc (N, 3) m/s^2, rot (N, 3, 3) world-from-IMU, pos (N, 3)
      m, vel (N, 3) m/s, ``meta["gyro_bias"]`` (N, 3) rad/s and ``meta["acc_bias"]`` (N, 3)
      m/s^2 (the ground-truth biases at the IMU instants), ``meta["domain"] == "mav"``.

    Raises:
      DataFormatError: naming the file and line for a malformed row (see
        :func:`parse_asl_csv`), a value outside the physical bounds (:func:`check_bounds`:
        rates, accelerations, positions), a missing folder or file, ground-truth timestamps
        that do not increase, a ground-truth gap over ``EUROC_MAX_TRUTH_GAP`` s (interpolating
        across it would invent poses), an unnormalisable quaternion, or no IMU sample inside
        the truth.
    """
    if not os.path.isdir(seq_dir):
        raise DataFormatError(seq_dir, None, "EuRoC sequence folder not found")
    a = read_asl_tables(seq_dir, max_truth_gap_s=EUROC_MAX_TRUTH_GAP)
    ts, imu, keep, head, tg, gt = a.imu_t_ns, a.imu, a.keep, a.imu_head, a.truth_t_ns, a.truth
    imu_path, gt_path = a.imu_path, a.truth_path
    inside = keep & (ts >= tg[0]) & (ts <= tg[-1])
    idx = np.nonzero(inside)[0]
    if idx.size < 2:
        raise DataFormatError(imu_path, None, f"fewer than 2 IMU samples inside the ground-truth "
                              f"time span of {gt_path}")
    before = int(np.count_nonzero(keep[: idx[0]]))
    after = int(np.count_nonzero(keep[idx[-1] + 1:]))
    t_ns = ts[idx]
    j = np.clip(np.searchsorted(tg, t_ns, side="right") - 1, 0, tg.size - 2)
    u = ((t_ns - tg[j]).astype(np.float64) / (tg[j + 1] - tg[j]).astype(np.float64))[:, None]
    lin = gt[j] + u * (gt[j + 1] - gt[j])
    quat_xyzw = gt[:, [4, 5, 6, 3]]
    rot_g = lie.quat_xyzw_to_matrix_f64(quat_xyzw)
    rel = np.einsum("nji,njk->nik", rot_g[j], rot_g[j + 1])
    rot = rot_g[j] @ lie.so3_exp_f64(u * lie.so3_log_f64(rel))
    v = imu[idx]
    return ImuSequence(
        name=name or os.path.basename(os.path.normpath(seq_dir)),
        t=(t_ns - t_ns[0]).astype(np.float64) * 1e-9,
        gyro=v[:, 0:3].copy(),
        acc=v[:, 3:6].copy(),
        rot=rot,
        pos=lin[:, 0:3].copy(),
        vel=lin[:, 7:10].copy(),
        meta={
            "domain": "mav",
            "source": "euroc",
            "rate_hz": 200.0,
            "units": dict(UNITS),
            "files": [imu_path, gt_path],
            "t0_ns": int(t_ns[0]),
            "gyro_bias": lin[:, 10:13].copy(),
            "acc_bias": lin[:, 13:16].copy(),
            "dropped_outside_truth": (before, after),
            "first_line": int(idx[0] + head + 1),
        },
    )


def find_euroc_sequence(root: str, seq: str) -> str:
    """The folder of EuRoC sequence ``seq`` (e.g. "MH_01") under ``root``.

    Accepted: ``<root>/<seq>``, ``<root>/<seq>_<difficulty>`` (e.g. ``MH_01_easy``, as the
    ASL zips unpack) and the same one level deeper (``<root>/machine_hall/MH_01_easy``).

    Raises:
      DataFormatError: naming the paths looked for when none (or more than one) is there.
    """
    pats = [os.path.join(root, seq), os.path.join(root, f"{seq}_*"),
            os.path.join(root, "*", seq), os.path.join(root, "*", f"{seq}_*")]
    found = sorted({p for pat in pats for p in glob.glob(pat) if os.path.isdir(p)})
    if len(found) != 1:
        what = "not found" if not found else f"is ambiguous ({', '.join(found)})"
        raise DataFormatError(os.path.join(root, seq), None,
                              f"EuRoC sequence folder {what}; looked for {', '.join(pats)}")
    return found[0]


def load_euroc(root: str, ids) -> list[ImuSequence]:
    """Read the EuRoC sequences ``ids`` (e.g. ["MH_04", "V1_03"]) under ``root``, named by id."""
    return [read_euroc_sequence(find_euroc_sequence(root, i), name=i) for i in ids]


# --------------------------------------------------------------------------------------------
# The euroc data source (pidio_jax.data.sources)
# --------------------------------------------------------------------------------------------
def data_block(c) -> None:
    """The euroc splits of a data config ``c``: the test split
    :data:`pidio_jax.data.splits.EUROC_TEST`, the 7 other sequences train (the rate, 200 Hz:
    window 400, chunk 20, strides 20 / 400, is :data:`SOURCE`'s)."""
    c.splits.train = tuple(i for i in EUROC_SEQUENCES if i not in EUROC_TEST)
    c.splits.test = tuple(EUROC_TEST)


def load(data_cfg, ids) -> dict[str, list[ImuSequence]]:
    """The sequences ``ids[split]`` ("MH_01" ... "V2_03") of each split under ``data_cfg.root``
    (:func:`load_euroc`), as {"train": [...], "test": [...], "val": [...]}."""
    return {split: load_euroc(data_cfg.root, list(ids[split]))
            for split in ("train", "test", "val")}


#: The euroc source (:class:`pidio_jax.registry.Source`): 200 Hz, so its configs use window
#: 400, chunk 20 and strides 20 / 400 (2 s and 0.1 s).
SOURCE = Source(
    "euroc", "EuRoC MAV: a micro aerial vehicle's 200 Hz IMU with motion-capture / laser "
    "tracker truth (ASL format)", "mav", HANDHELD_NOISE, data_block, load,
    root_env="EUROC_ROOT",
    root_what="EuRoC root (the folder holding the MH_01.../V2_03... sequence folders)",
    rate=Rate.fixed(200))
