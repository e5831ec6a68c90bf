"""experiments.tables: the generated regions of README.md / docs, the paired statistics, and
the headline cells against values computed by hand from the committed results."""

from __future__ import annotations

import io
import json
import os

import numpy as np
import pytest

from experiments import tables

ROOT = tables.ROOT


def test_committed_regions_match_the_summaries():
    """Every generated region present in README.md / docs/*.md is what the summaries give."""
    bodies = tables.build(ROOT)
    stale = []
    for path in tables.markdown_files(ROOT):
        with open(path, encoding="utf-8") as f:
            text = f.read()
        for name, body in tables.regions_in(text).items():
            if name in bodies and body != bodies[name]:
                stale.append(f"{path}: {name}")
    assert not stale, "stale generated regions (run python -m experiments.tables): " + \
        ", ".join(stale)


def _cell_mean_std(results_dir, mode, seq, metric, seeds=3):
    vals = []
    for k in range(seeds):
        with open(os.path.join(ROOT, "results", results_dir, f"{mode}_seed{k}",
                               "results.json")) as f:
            r = json.load(f)
        vals.append(r["average"][metric] if seq == "average" else r["sequences"][seq][metric])
    return np.mean(vals), np.std(vals, ddof=1)


def test_headline_cells_by_hand():
    drv = tables.headline_driving(ROOT).splitlines()
    # 05, IO-Net, t_rel: 3 significant digits for the mean, 2 for the std (as the README)
    m, s = _cell_mean_std("paper_driving", "raw", "drive_05", "t_rel")
    row05 = next(r for r in drv if r.startswith("| 05 |")).split(" | ")
    assert row05[1].startswith(f"**{m:.3g} ± {s:.2g}** / ")
    assert row05[1].endswith("[18.6 / 0.035]")
    # the average row of PI-Net (Accurate): its r_rel is not the lowest, so not bold
    m, s = _cell_mean_std("paper_driving", "accurate", "average", "r_rel")
    avg = next(r for r in drv if r.startswith("| **avg.** |")).split(" | ")
    assert avg[3].rstrip(" |") == f"7.26 ± 1.5 / {m:.3g} ± {s:.2g} [8.3 / 0.017]"
    hh = tables.headline_handheld(ROOT).splitlines()
    m, s = _cell_mean_std("paper_handheld", "forster", "handheld/data4/imu3", "disp_err")
    row = next(r for r in hh if r.startswith("| data4/imu3 |")).split(" | ")
    assert row[2] == f"**{m:.3g} ± {s:.2g}** [4.05]"
    assert row[3] == "8.60 ± 0.34 [4.14] |"  # the trailing zero kept, as the README prints it


def test_paired_stats_against_numpy():
    fo = [7.0, 8.5, None, 6.0]
    ac = [6.5, 8.75, 3.0, 6.25]
    s = tables.paired_stats(fo, ac)
    f = np.array([7.0, 8.5, 6.0])
    a = np.array([6.5, 8.75, 6.25])
    assert s["n"] == 3 and s["favour_accurate"] == 1
    np.testing.assert_allclose(s["diff"], a - f)
    np.testing.assert_allclose(s["diff"].mean(), np.mean([-0.5, 0.25, 0.25]))
    np.testing.assert_allclose(s["diff"].std(ddof=1), np.std([-0.5, 0.25, 0.25], ddof=1))


def _fake_pair(root, name, forster, accurate, metric="t_rel"):
    for mode, vals in (("forster", forster), ("accurate", accurate)):
        for k, v in enumerate(vals):
            d = root / "results" / name / f"{mode}_seed{k}"
            d.mkdir(parents=True)
            (d / "results.json").write_text(json.dumps(
                {"sequences": {"s": {metric: v, "r_rel": 0.01}},
                 "average": {metric: v, "r_rel": 0.01}}))


def test_paired_table_rows_and_not_run(tmp_path):
    _fake_pair(tmp_path, "paper_driving", [7.0, 8.0, 9.0], [6.0, 8.5, 8.0])
    text = tables.paired_table(str(tmp_path))
    row = next(r for r in text.splitlines() if r.startswith("| driving | 100 | point | t_rel"))
    d = np.array([-1.0, 0.5, -1.0])
    assert f"{d.mean():.2g} ± {d.std(ddof=1):.2g}" in row and "2 of 3" in row
    assert "| handheld | 100 | point | disp. err. (%) | not run |" in text


def test_fill_check_and_missing_region(tmp_path):
    md = tmp_path / "README.md"
    md.write_text("intro\n<!-- generated:a -->\nold\n<!-- /generated:a -->\nrest\n")
    bodies = {"a": "new table\n", "b": "other\n"}
    out = io.StringIO()
    # --check: a stale region and a missing one are errors, the file is left alone
    assert tables.update([str(md)], bodies, check=True, out=out) == 1
    assert "-old" in out.getvalue() and "+new table" in out.getvalue()
    assert "error: no file has the region 'b'" in out.getvalue()
    assert "old" in md.read_text()
    # normal mode: rewritten, the missing region only warned about
    out = io.StringIO()
    assert tables.update([str(md)], bodies, check=False, out=out) == 0
    assert "warning: no file has the region 'b'" in out.getvalue()
    assert md.read_text() == ("intro\n<!-- generated:a -->\nnew table\n"
                              "<!-- /generated:a -->\nrest\n")
    # up to date but a region missing: still an error under --check
    assert tables.update([str(md)], bodies, check=True, out=io.StringIO()) == 1
    # up to date: --check passes for the region present
    assert tables.update([str(md)], {"a": "new table\n"}, check=True, out=io.StringIO()) == 0


def test_main_check_exit_codes(tmp_path):
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "results.md").write_text(
        "<!-- generated:paired_analysis -->\nstale\n<!-- /generated:paired_analysis -->\n")
    assert tables.main(["--check", f"--root={tmp_path}"]) == 1
    assert tables.main([f"--root={tmp_path}"]) == 0
    text = (tmp_path / "docs" / "results.md").read_text()
    assert "| driving | 100 | point | t_rel (%) | not run |" in text


@pytest.mark.filterwarnings("ignore::UserWarning")  # matplotlib: glyphs of the fonts
def test_figure_written(tmp_path):
    _fake_pair(tmp_path, "paper_driving", [7.0, 8.0], [6.0, 8.5])
    study = tmp_path / "results" / "preintegration_study" / "synthetic_driving"
    study.mkdir(parents=True)
    row = {"rate_hz": 100.0, "horizon_s": 0.1,
           "median": {"forster": {"vel": 0.02}, "accurate": {"vel": 0.01}},
           "gain_pct": {"vel": 50.0}}
    (study / "results.json").write_text(json.dumps(
        {"domain": "synthetic_driving", "sampling": "point", "rows": [row]}))
    pts = tables.figure_points(str(tmp_path))
    assert pts == [{"domain": "driving", "rate": 100, "sampling": "point", "metric": "t_rel",
                    "forster": (0.02, 7.5), "accurate": (0.01, 7.25),
                    "forster_std": float(np.std([7.0, 8.0], ddof=1)),
                    "accurate_std": float(np.std([6.0, 8.5], ddof=1))}]
    path = tables.write_figure(str(tmp_path))
    assert os.path.getsize(path) > 1000


def _results(results_dir, mode, seed):
    with open(os.path.join(ROOT, "results", results_dir, f"{mode}_seed{seed}",
                           "results.json")) as f:
        return json.load(f)


def _best_val_loss(results_dir, mode, seed):
    with open(os.path.join(ROOT, "results", results_dir, f"{mode}_seed{seed}",
                           "metrics.jsonl")) as f:
        rows = [json.loads(line) for line in f if line.strip()]
    return min(r["val_loss"] for r in rows if r.get("split") == "epoch" and "val_loss" in r)


def _row(text, *prefix):
    start = "| " + " | ".join(prefix) + " |"
    return next(r for r in text.splitlines() if r.startswith(start)).split(" | ")


def test_e2e_comparison_cells_by_hand():
    text = tables.e2e_comparison(ROOT)
    # driving, e2e accurate: t_rel 3 significant digits / r_rel 3 digits, std 1 digit
    t = [_results("e2e_driving", "accurate_e2e", k)["average"]["t_rel"] for k in range(3)]
    r = [_results("e2e_driving", "accurate_e2e", k)["average"]["r_rel"] for k in range(3)]
    row = _row(text, "driving", "e2e accurate")
    assert row[2] == (f"{np.mean(t):#.3g} ± {np.std(t, ddof=1):#.2g} / "
                      f"{np.mean(r):.3g} ± {np.std(r, ddof=1):.1g}")
    assert row[2] == "8.48 ± 1.8 / 0.0157 ± 0.0007"
    # handheld, PI-Net Forster: the best validation loss of each seed from metrics.jsonl
    row = _row(text, "handheld", "PI-Net Forster")
    assert row[4] == ", ".join(f"{_best_val_loss('e2e_handheld', 'forster', k):.3f}"
                               for k in range(3)) + " |"


def test_e2e_calibration_cells_by_hand():
    # the residual ||M_g T_g - I||_F of seed 0, T_g the inverse of the planted calibration
    cal = _results("e2e_handheld", "forster_e2e", 0)["calibration"]
    t_g = np.linalg.inv(np.array(cal["planted"]["calibration"]["gyro_matrix"]))
    res = np.linalg.norm(np.array(cal["learned"]["gyro_matrix"]) @ t_g - np.eye(3))
    row = _row(tables.e2e_calibration(ROOT), "handheld", "Forster e2e")
    assert row[-1].startswith(f"{res:.2g}, ")
    # the gyro study: the largest misalignment over the seeds, in degrees
    mis = []
    for k in range(3):
        cal = _results("e2e_rot_avg_handheld", "accurate_e2e", k)["calibration"]
        t_g = np.linalg.inv(np.array(cal["planted"]["calibration"]["gyro_matrix"]))
        err = np.array(cal["learned"]["gyro_matrix"]) @ t_g - np.eye(3)
        mis.append(np.degrees(np.abs(err - np.diag(np.diag(err))).max()))
    row = _row(tables.e2e_gyro(ROOT), "handheld, averaged", "e2e + rotation term")
    assert row[4] == f"{min(mis):#.2g}–{max(mis):#.2g}°" == "0.022–0.034°"
    # the whole calibration: the accelerometer bias against the device's, relative to its size
    rel = []
    for k in range(3):
        cal = _results("e2e_gn_avg_driving", "forster_e2e", k)["calibration"]
        b_dev = np.array(cal["planted"]["calibration"]["acc_bias"])
        rel.append(np.linalg.norm(np.array(cal["learned"]["acc_bias"]) - b_dev)
                   / np.linalg.norm(b_dev))
    row = _row(tables.e2e_full_calibration(ROOT), "driving", "e2e Forster")
    assert row[7].endswith(f", {min(rel):#.2g}–{max(rel):#.2g}x")


def test_ranges_and_per_seed_texts():
    assert tables._range([3.1e-4, 3.2e-4]) == "3.1–3.2e-4"
    assert tables._range([0.0014, 0.0016], " %") == "0.0014–0.0016 %"
    assert tables._range([1.5, 1.52], "°") == "1.5°"
    assert tables._relative([0.15, 0.16]) == "15–16 %"
    assert tables._relative([3.5, 3.7]) == "3.5–3.7x"
    # 3 digits only where 2 would print two seeds alike
    assert tables._per_seed([0.051, 0.059, 0.067]) == "0.051, 0.059, 0.067"
    assert tables._per_seed([0.0267, 0.02671, 0.0266]) == "0.0267, 0.0267, 0.0266"


def _study_row(rate, horizon, forster, accurate, theta=0.01, gain_pos=0.0):
    return {"rate_hz": rate, "horizon_s": horizon, "theta_deg": theta,
            "median": {"forster": {"vel": forster}, "accurate": {"vel": accurate}},
            "gain_pct": {"vel": 100 * (forster - accurate) / forster, "pos": gain_pos}}


def _write_study(root, dirname, domain, sampling, rows):
    d = root / "results" / "preintegration_study" / dirname
    d.mkdir(parents=True)
    (d / "results.json").write_text(json.dumps(
        {"domain": domain, "sampling": sampling, "rows": rows}))


def test_physics_table_against_the_committed_studies():
    text = tables.physics_table(ROOT)
    with open(os.path.join(ROOT, "results", "preintegration_study", "synthetic_driving_point",
                           "results.json")) as f:
        study = json.load(f)
    r = next(r for r in study["rows"] if r["rate_hz"] == 100 and r["horizon_s"] == 2)
    f_, a_ = r["median"]["forster"]["vel"], r["median"]["accurate"]["vel"]
    gain = 100 * (f_ - a_) / f_
    row = _row(text, "100", "2")
    assert row[3] == f"{f_:.3g} → {a_:.3g}, +{gain:.0f}%" == "0.0044 → 0.00331, +25%"
    with open(os.path.join(ROOT, "results", "preintegration_study", "synthetic_handheld_point",
                           "results.json")) as f:
        hh = next(r for r in json.load(f)["rows"] if r["rate_hz"] == 100 and r["horizon_s"] == 2)
    assert row[2] == f"{r['theta_deg']:.3g} / {hh['theta_deg']:.3g}" == "0.0141 / 0.267"
    hf, ha = hh["median"]["forster"]["vel"], hh["median"]["accurate"]["vel"]
    assert row[5] == f"{hf:.3g} → {ha:.3g}, +{100 * (hf - ha) / hf:.0f}%"
    assert "The aggressive domain (`synthetic_aggressive`), point samples:" in text


def test_physics_table_keys_on_the_files_fields(tmp_path):
    # directory names do not matter: the domain and sampling fields inside each file do
    _write_study(tmp_path, "a", "synthetic_handheld", "average",
                 [_study_row(100.0, 0.1, 0.02, 0.0002)])
    _write_study(tmp_path, "b", "synthetic_driving", "point",
                 [_study_row(100.0, 0.1, 0.00136, 0.00132, theta=0.0107, gain_pos=-1.4)])
    row = _row(tables.physics_table(str(tmp_path)), "100", "0.1")
    assert row[2:] == ["0.0107 / 0.01", "0.00136 → 0.00132, +3%", "-1%", "not run", "not run",
                       "not run / +99% |"]
    _write_study(tmp_path, "c", "synthetic_driving", "point", [])
    with pytest.raises(tables.UserError, match="a second study of domain 'driving'"):
        tables.load_studies(str(tmp_path))


def test_feature_swap_stats_by_hand(tmp_path):
    # two seeds; each network on its own and on the other method's features
    seeds = {"0": {"forster": {"forster": {"disp_err": 10.0}, "accurate": {"disp_err": 10.5}},
                   "accurate": {"accurate": {"disp_err": 9.0}, "forster": {"disp_err": 8.0}}},
             "1": {"forster": {"forster": {"disp_err": 12.0}, "accurate": {"disp_err": 12.1}},
                   "accurate": {"accurate": {"disp_err": 11.0}, "forster": {"disp_err": 11.4}}}}
    summary = {"study": "s", "domain": "handheld", "rate_hz": 100, "sampling": "average",
               "seeds": seeds}
    st = tables.swap_stats(summary, "disp_err")
    np.testing.assert_allclose(sorted(st["swap"]), sorted([0.5, -1.0, 0.1, 0.4]))
    # seed spread: std over seeds of each method on its own features, averaged over methods
    np.testing.assert_allclose(st["spread"], np.mean([np.std([10, 12], ddof=1),
                                                      np.std([9, 11], ddof=1)]))
    d = tmp_path / "results" / "feature_swap"
    d.mkdir(parents=True)
    (d / "s.json").write_text(json.dumps(summary))
    row = next(r for r in tables.feature_swap_table(str(tmp_path)).splitlines()
               if r.startswith("| handheld"))
    swap = np.array([0.5, -1.0, 0.1, 0.4])
    assert f"{swap.mean():.2g} ± {swap.std(ddof=1):.2g}" in row
    assert "11 ± 1.4 → 11.3 ± 1.1" in row  # Forster-trained: own (10, 12) → accurate (10.5, 12.1)


def _filter_summary(domain, variant, seed, values):
    """A hand-made filter-study summary: ``values`` {row: (ate, rte, nees)}, step NEES 7."""
    avg = {row: {"ate": a, "rte_60s": r, "nees": n} for row, (a, r, n) in values.items()}
    return {"domain": domain, "variant": variant, "seed": seed, "average": avg,
            "step_nees": 7.0 + seed}


def test_filter_study_table_by_hand(tmp_path):
    base = tmp_path / "results" / "filter_study" / "handheld"
    runs = {  # (seed): filter ATE, network ATE; IMU alone and standing still per seed
        0: {"filter": (1.0, 0.5, 6.0), "network (chained)": (3.0, 1.5, None),
            "IMU alone": (40.0, 20.0, 2.0), "standing still": (5.0, 2.0, None)},
        1: {"filter": (2.0, 0.7, 8.0), "network (chained)": (5.0, 2.5, None),
            "IMU alone": (60.0, 30.0, 4.0), "standing still": (5.0, 2.0, None)},
    }
    for seed, values in runs.items():
        for variant in ("fixed", "head_nll"):
            d = base / f"{variant}_seed{seed}"
            d.mkdir(parents=True)
            (d / "summary.json").write_text(json.dumps(
                _filter_summary("handheld", variant, seed, values)))
    text = tables.filter_study_table(str(tmp_path))
    rows = {tuple(c.strip() for c in line.strip("|").split("|")[:3]):
            [c.strip() for c in line.strip("|").split("|")[3:]]
            for line in text.splitlines()[2:]}
    std = np.std([1.0, 2.0], ddof=1)  # 0.7071
    assert rows[("handheld", "no head (fixed Σ), geodesic loss", "filter")] == \
        ["1.5 ± 0.71", "0.6 ± 0.14", "7 ± 1.4", "2"]
    assert f"{std:.2g}" == "0.71"
    assert rows[("handheld", "head, NLL loss", "network (chained)")] == \
        ["4 ± 1.4", "2 ± 0.71", "7.5 ± 0.71", "2"]  # the network's NEES: of its steps
    assert rows[("handheld", "any", "IMU alone")] == ["50 ± 14", "25 ± 7.1", "3 ± 1.4", "2"]
    assert rows[("handheld", "any", "standing still")] == ["5 ± 0", "2 ± 0", "n/a", "2"]
    assert rows[("handheld", "head, geodesic loss", "not run")] == ["n/a"] * 3 + ["0"]
    assert rows[("driving", "all", "not run")] == ["n/a"] * 3 + ["0"]
