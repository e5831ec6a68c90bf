"""The results tables of README.md and docs/*.md, generated from the committed summaries.

    python -m experiments.tables            # rewrite the generated regions
    python -m experiments.tables --check    # exit 1 with a diff where a region is stale
    python -m experiments.tables --figures  # also write docs/figures/paired_feature_vs_model.png
                                            # and docs/figures/transfer_study.png

A generated region is the text between the marker lines ``<!-- generated:NAME -->`` and
``<!-- /generated:NAME -->``; everything outside the markers is left as it is. The regions are
built only from files under ``results/`` (each reproduce DIR's ``<model>_seed<k>/results.json``
and the physics studies' ``results/preintegration_study/*/results.json``):

- ``headline_driving``: per test sequence, IO-Net / PI-Net Forster / PI-Net accurate, t_rel (%)
  / r_rel (deg/m), mean ± std over seeds, the paper's Table I value in brackets
  (``results/paper_driving``);
- ``headline_handheld``: the displacement error (%), Table II in brackets
  (``results/paper_handheld``);
- ``learning_comparison``: per domain, rate and sampling mode, the two PI-Nets' main metric and
  the command of the run;
- ``paired_analysis``: the same pairs seed by seed (see :func:`paired_stats`);
- ``feature_vs_model_figure``: the figure of the features' error against the models';
- ``physics_study``: the physics study's median velocity / position errors, Forster against
  accurate, per rate and horizon (``results/preintegration_study/<domain>_<sampling>``);
- ``filter_study``: the error-state EKF against the chained network, the IMU alone and
  standing still per synthetic domain and model variant (``results/filter_study``,
  ``python -m experiments.filter_study``; see :func:`filter_study_table`);
- ``transfer_zeroshot``, ``transfer_finetune``, ``transfer_figure``: the transfer study of the
  shipped models on a held-out randomized domain, zero-shot and fine-tuned against from scratch
  per minutes of data (``results/transfer_study``, ``python -m experiments.transfer_study``;
  see :func:`transfer_finetune_table`); ``transfer_dev``: the same on its development domain,
  where the fine-tuning recipe is chosen (``results/transfer_study_dev``, ``--domain=dev``;
  :func:`transfer_dev_region`); ``transfer_within_dev``, ``transfer_within_zeroshot`` and
  ``transfer_within``: the within-distribution pair's (``results/transfer_study_within_dev``,
  ``results/transfer_study_within``);
- ``e2e_study_1`` ... ``e2e_study_4``: the end-to-end PI-Net and its learned calibration
  (``results/e2e_*``; see :func:`e2e_comparison`, :func:`e2e_calibration`, :func:`e2e_gyro`,
  :func:`e2e_full_calibration`).

A region named in the files but not built here, or built but missing from every file, is a
warning; under ``--check`` a missing region is an error too. Every table goes through
:func:`pidio_jax.evaluation_io.markdown_table` and every number through
:func:`pidio_jax.evaluation_io.format_stat`; the headline tables' cells are those of
``experiments.reproduce``'s tables (:func:`experiments.reporting.row_cells`: one number format,
one bold rule).
"""

from __future__ import annotations

import difflib
import functools
import glob
import json
import os
import re
import sys
from collections.abc import Callable, Mapping, Sequence

import matplotlib.ticker
import numpy as np

from experiments import reporting
from pidio_jax import evaluation_io
from pidio_jax.errors import UserError

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RESULTS = "results"
FIGURE = "paired_feature_vs_model.png"
#: One colour per IMU rate in the figure (line style: the sampling mode).
RATE_COLORS = {100: "tab:blue", 20: "tab:orange", 200: "tab:green", 50: "tab:red",
               10: "tab:purple"}
#: Where the figure goes: beside the docs page that shows it (docs/study_preintegration.md).
FIGURE_DIR = os.path.join("docs", "figures")

#: The Forster / accurate pairs: (domain, rate Hz, sampling, results dir, command).
PAIRS = (
    ("driving", 100, "point", "paper_driving",
     "python -m experiments.reproduce --domain=synthetic_driving --variant=paper --seeds=3 "
     "--workdir=results/paper_driving"),
    ("driving", 20, "point", "paper_driving_20hz",
     "python -m experiments.reproduce --domain=synthetic_driving --variant=paper --seeds=3 "
     "--models=forster,accurate --config.data.rate_hz=20 --workdir=results/paper_driving_20hz"),
    ("handheld", 100, "point", "paper_handheld",
     "python -m experiments.reproduce --domain=synthetic_handheld --variant=paper --seeds=3 "
     "--config.max_train_windows=8192 --config.num_epochs=16 --workdir=results/paper_handheld"),
    ("driving", 100, "average", "avg_driving",
     "python -m experiments.reproduce --domain=synthetic_driving --variant=paper --seeds=3 "
     "--models=forster,accurate --config.data.sampling=average --config.data.intrinsics=none "
     "--workdir=results/avg_driving"),
    ("driving", 20, "average", "avg_driving_20hz",
     "python -m experiments.reproduce --domain=synthetic_driving --variant=paper --seeds=3 "
     "--models=forster,accurate --config.data.sampling=average --config.data.intrinsics=none "
     "--config.data.rate_hz=20 --workdir=results/avg_driving_20hz"),
    ("handheld", 100, "average", "avg_handheld",
     "python -m experiments.reproduce --domain=synthetic_handheld --variant=paper --seeds=3 "
     "--models=forster,accurate --config.data.sampling=average --config.data.intrinsics=none "
     "--config.max_train_windows=8192 --config.num_epochs=16 --workdir=results/avg_handheld"),
    ("handheld", 20, "average", "avg_handheld_20hz",
     "python -m experiments.reproduce --domain=synthetic_handheld --variant=paper --seeds=3 "
     "--models=forster,accurate --config.data.sampling=average --config.data.intrinsics=none "
     "--config.max_train_windows=8192 --config.num_epochs=16 --config.data.rate_hz=20 "
     "--workdir=results/avg_handheld_20hz"),
)
#: The main metric of each domain (lower is better).
MAIN_METRIC = {"driving": "t_rel", "handheld": "disp_err"}
#: The features' horizon of the figure (s): a PI-Net chunk of 10 samples at 100 Hz.
FEATURE_HORIZON_S = 0.1

#: Generated regions that other commands write (from the code, or from a benchmark run).
OTHER_REGIONS = {"module_layers": "python -m experiments.modules",
                 "memory_benchmark": "python -m experiments.benchmark_memory --write",
                 "filter_benchmark": "python -m experiments.benchmark_filter --write"}
_MARKER = re.compile(r"^<!-- generated:(?P<name>[\w.-]+) -->\n(?P<body>.*?)"
                     r"^<!-- /generated:(?P=name) -->$", re.S | re.M)


# ------------------------------------------------------------------------- reading


def _load_json(path: str):
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise UserError(f"{path}: cannot read ({e})") from None


def seed_dirs(results_dir: str, mode: str) -> list[str]:
    """The run dirs ``<results_dir>/<mode>_seed<k>`` with a results.json, k = 0, 1, ..."""
    out = []
    while os.path.isfile(os.path.join(
            p := os.path.join(results_dir, reporting.run_dir_name(mode, len(out))),
            "results.json")):
        out.append(p)
    return out


def load_seeds(results_dir: str, mode: str) -> list[dict]:
    """The results.json of each run dir of :func:`seed_dirs`."""
    return [_load_json(os.path.join(p, "results.json")) for p in seed_dirs(results_dir, mode)]


# ------------------------------------------------------------------------- headline


def headline_table(results_dir: str, metrics: Sequence[str],
                   short: Callable[[str], str]) -> str:
    """The README's headline table of a reproduce DIR: a row per test sequence and the
    average, a column per paper model; each cell the metrics' cells of
    :func:`experiments.reporting.row_cells` (mean ± std over seeds, the row's best of each
    metric in bold) joined by "/", then the paper's values in brackets."""
    runs = {m: load_seeds(results_dir, m) for m in reporting.PAPER_MODELS}
    runs = {m: v for m, v in runs.items() if v}
    if not runs:
        return f"not run (no {results_dir}/<model>_seed<k>/results.json)\n"
    seqs = list(next(iter(runs.values()))[0]["sequences"])
    rows = []
    for seq, texts in reporting.row_cells(runs, metrics):
        cells = []
        for m in runs:
            refs = [reporting.paper_value(k, seq, m, seqs) for k in metrics]
            ref = (" [" + " / ".join(reporting.paper_text(r) for r in refs) + "]"
                   if all(r is not None for r in refs) else "")
            cells.append(" / ".join(texts[m, k] for k in metrics) + ref)
        rows.append(["**avg.**" if seq == "average" else short(seq)] + cells)
    header = ["test seq."] + [reporting.HEADLINE_NAMES.get(m, m) for m in runs]
    return evaluation_io.markdown_table(header, rows)


def headline_driving(root: str) -> str:
    return headline_table(os.path.join(root, RESULTS, "paper_driving"), ("t_rel", "r_rel"),
                          lambda s: s.removeprefix("drive_"))


def headline_handheld(root: str) -> str:
    return headline_table(os.path.join(root, RESULTS, "paper_handheld"), ("disp_err",),
                          lambda s: s.removeprefix("handheld/"))


# ------------------------------------------------------------------------- paired analysis


def paired_stats(forster: Sequence, accurate: Sequence) -> dict:
    """Seed-paired comparison of the two PI-Nets (seed k of both shares initialisation,
    shuffling and dropout).

    Args:
      forster, accurate: the metric per seed (index = seed); None or non-finite entries drop
        that seed from the pair statistics.

    Returns:
      {"n": pairs, "forster": per-seed values of the pairs, "accurate": likewise,
      "diff": accurate − Forster per pair, "favour_accurate": pairs where accurate is lower}.
    """
    pairs = [(f, a) for f, a in zip(forster, accurate, strict=False)
             if f is not None and a is not None and np.isfinite(f) and np.isfinite(a)]
    f = np.asarray([p[0] for p in pairs], np.float64)
    a = np.asarray([p[1] for p in pairs], np.float64)
    return {"n": len(pairs), "forster": f, "accurate": a, "diff": a - f,
            "favour_accurate": int(np.sum(a < f))}


def _signed(values) -> str:
    text = evaluation_io.format_stat(values, digits=2, std_digits=2)
    return text if text.startswith(("-", "n/a")) else "+" + text


def paired_table(root: str) -> str:
    """A row per (domain, rate, sampling) pair of :data:`PAIRS`: each PI-Net's main metric
    (mean ± std over seeds), the mean paired difference accurate − Forster ± its std, and how
    many seeds favour accurate; "not run" where the results dir is missing."""
    rows = []
    for domain, rate, sampling, name, _ in PAIRS:
        d = os.path.join(root, RESULTS, name)
        metrics = (MAIN_METRIC[domain],) + (("r_rel",) if domain == "driving" else ())
        fo, ac = load_seeds(d, "forster"), load_seeds(d, "accurate")
        for k in metrics:
            label = [domain, f"{rate}", sampling, reporting.evaluation.METRIC_LABELS[k]]
            if not fo or not ac:
                rows.append(label + ["not run"] * 4)
                continue
            s = paired_stats(reporting.seed_values(fo, k), reporting.seed_values(ac, k))
            rows.append(label + [evaluation_io.format_stat(s["forster"]),
                                 evaluation_io.format_stat(s["accurate"]), _signed(s["diff"]),
                                 f"{s['favour_accurate']} of {s['n']}"])
    header = ["domain", "rate (Hz)", "sampling", "metric", "PI-Net Forster",
              "PI-Net accurate", "accurate − Forster (paired)", "seeds favouring accurate"]
    return (evaluation_io.markdown_table(header, rows)
            + "\nLower is better; mean ± sample std over seeds; the difference is taken seed by "
              "seed (the same initialisation, shuffling and dropout), negative where accurate "
              "preintegration helps.\n")


#: Where ``experiments.feature_swap`` summaries are committed (one JSON per study dir).
FEATURE_SWAP = "feature_swap"


def swap_stats(summary: Mapping, metric: str) -> dict:
    """Per-seed statistics of a feature-swap summary (``experiments.feature_swap``):
    ``own`` (each network on its own features, both methods pooled), ``swap`` (the change when
    fed the other method's features: other − own, both networks pooled), ``spread`` (the seed
    std of each method on its own features, averaged over the two methods)."""
    own, swap, per_method = [], [], {m: [] for m in ("forster", "accurate")}
    for per in summary["seeds"].values():
        for trained, other in (("forster", "accurate"), ("accurate", "forster")):
            mine = float(per[trained][trained][metric])
            own.append(mine)
            per_method[trained].append(mine)
            swap.append(float(per[trained][other][metric]) - mine)
    spread = [float(np.std(v, ddof=1)) for v in per_method.values() if len(v) > 1]
    return {"own": own, "swap": swap, "spread": float(np.mean(spread)) if spread else None,
            "n": len(summary["seeds"])}


def feature_swap_table(root: str) -> str:
    """A row per committed feature-swap summary: the main metric of each PI-Net on its own
    and on the other method's features, the swap's effect, and the seed spread beside it."""
    files = sorted(glob.glob(os.path.join(root, RESULTS, FEATURE_SWAP, "*.json")))
    rows = []
    for f in files:
        summ = _load_json(f)
        domain = summ["domain"]
        k = MAIN_METRIC[domain]
        st = swap_stats(summ, k)
        cells = []
        for trained, other in (("forster", "accurate"), ("accurate", "forster")):
            a = [float(p[trained][trained][k]) for p in summ["seeds"].values()]
            b = [float(p[trained][other][k]) for p in summ["seeds"].values()]
            cells.append(f"{evaluation_io.format_stat(a)} → {evaluation_io.format_stat(b)}")
        rows.append([domain, f"{summ['rate_hz']}", summ["sampling"],
                     reporting.evaluation.METRIC_LABELS[k], *cells, _signed(st["swap"]),
                     f"{st['spread']:.2g}" if st["spread"] is not None else "n/a",
                     f"`python -m experiments.feature_swap --study=runs/{summ['study']} "
                     f"--out={RESULTS}/{FEATURE_SWAP}/{os.path.basename(f)}`"])
    if not rows:
        return "No feature-swap summary committed yet.\n"
    header = ["domain", "rate (Hz)", "sampling", "metric",
              "Forster-trained: own → accurate features", "accurate-trained: own → Forster "
              "features", "swap effect (other − own)", "seed spread (std)", "command"]
    return (evaluation_io.markdown_table(header, rows)
            + "\nThe same checkpoints (best by validation loss) evaluated on the test split with "
              "their own and with the other method's PI features; mean ± sample std over seeds "
              "(the swap effect pooled over both networks). A swap effect far inside the seed "
              "spread means the networks do not resolve the difference between the two feature "
              "sets.\n")


def recorded_command(results_dir: str, domain: str) -> str | None:
    """The reproduce command recorded by ``<results_dir>/results.json`` (variant, seeds,
    models, overrides), or None without one."""
    p = os.path.join(results_dir, "results.json")
    if not os.path.isfile(p):
        return None
    r = _load_json(p)
    models = [m for m, _ in reporting.MODELS if m in r.get("runs", {})]
    parts = ["python -m experiments.reproduce", f"--domain=synthetic_{domain}"]
    if r.get("variant"):
        parts.append(f"--variant={r['variant']}")
    parts.append(f"--seeds={r.get('seeds', 1)}")
    if models and tuple(models) != reporting.PAPER_MODELS:
        parts.append("--models=" + ",".join(models))
    parts += [f"--config.{k}={v}" for k, v in (r.get("overrides") or {}).items()]
    root = os.path.dirname(os.path.dirname(os.path.abspath(results_dir)))
    parts.append(f"--workdir={os.path.relpath(results_dir, root)}")
    return " ".join(parts)


def learning_table(root: str) -> str:
    """Per pair of :data:`PAIRS`: the two PI-Nets' main metric (average over the test
    sequences, mean ± std over seeds) and the command that produced it."""
    rows = []
    for domain, rate, sampling, name, command in PAIRS:
        d = os.path.join(root, RESULTS, name)
        k = MAIN_METRIC[domain]
        fo, ac = load_seeds(d, "forster"), load_seeds(d, "accurate")
        cells = ([evaluation_io.format_stat(reporting.seed_values(fo, k)),
                  evaluation_io.format_stat(reporting.seed_values(ac, k))] if fo and ac
                 else ["not run", "not run"])
        rows.append([domain, f"{rate}", sampling, reporting.evaluation.METRIC_LABELS[k], *cells,
                     f"`{recorded_command(d, domain) or command}`"])
    header = ["domain", "rate (Hz)", "sampling", "metric", "PI-Net Forster", "PI-Net accurate",
              "command"]
    return evaluation_io.markdown_table(header, rows) + "\nLower is better.\n"


# ------------------------------------------------------------------------- physics study


def load_studies(root: str) -> dict:
    """{(domain, sampling): results.json} of the physics studies
    ``results/preintegration_study/*/results.json``, keyed on each file's ``domain`` (without
    its ``synthetic_`` prefix) and ``sampling`` fields (``point`` when absent).

    Raises:
      UserError: naming a file without a ``domain`` or ``rows`` field, or two files of one
        (domain, sampling).
    """
    out, where = {}, {}
    for p in sorted(glob.glob(os.path.join(root, RESULTS, "preintegration_study", "*",
                                           "results.json"))):
        res = _load_json(p)
        if not isinstance(res, dict) or not isinstance(res.get("domain"), str) \
                or not isinstance(res.get("rows"), list):
            raise UserError(f"{p}: not a physics study's results (needs the fields 'domain' "
                            "and 'rows'; python -m experiments.preintegration_study writes it)")
        key = res["domain"].removeprefix("synthetic_"), res.get("sampling", "point")
        if key in out:
            raise UserError(f"{p}: a second study of domain {key[0]!r}, sampling {key[1]!r} "
                            f"(the first: {where[key]})")
        out[key], where[key] = res, p
    return out


def _study_row(study: Mapping | None, rate: float, horizon: float) -> dict | None:
    for r in (study or {}).get("rows", []):
        if r["rate_hz"] == rate and abs(r["horizon_s"] - horizon) < 1e-9:
            return r
    return None


def feature_error(study: Mapping, rate: float, method: str,
                  horizon: float = FEATURE_HORIZON_S) -> float | None:
    """Median velocity error (m/s) of ``method`` at ``rate`` and ``horizon`` in a physics
    study's results, or None when the study has no such row."""
    r = _study_row(study, rate, horizon)
    return None if r is None else r["median"][method]["vel"]


#: The domains side by side in the physics study's main table; other domains get a table each.
PHYSICS_DOMAINS = ("driving", "handheld")
_NOT_RUN = "not run"


def _gain(row: Mapping | None, quantity: str) -> str:
    """The accurate method's gain over Forster (%) as a signed integer."""
    if row is None:
        return _NOT_RUN
    g = int(round(row["gain_pct"][quantity]))
    return ("+" if g >= 0 else "") + evaluation_io.format_stat(g) + "%"


def _theta(row: Mapping | None) -> str:
    return _NOT_RUN if row is None else evaluation_io.format_stat(row["theta_deg"], digits=3)


def _vel(row: Mapping | None) -> str:
    """``Forster → accurate, gain`` of the median velocity error."""
    if row is None:
        return _NOT_RUN
    f, a = (evaluation_io.format_stat(row["median"][m]["vel"], digits=3)
            for m in ("forster", "accurate"))
    return f"{f} → {a}, {_gain(row, 'vel')}"


def _grid(studies: Sequence[Mapping]) -> list[tuple[float, float]]:
    """The (rate Hz, horizon s) of the studies' rows, in the order the files list them."""
    out = []
    for s in studies:
        for r in s["rows"]:
            if (key := (r["rate_hz"], r["horizon_s"])) not in out:
                out.append(key)
    return out


def physics_table(root: str) -> str:
    """The physics study (``results/preintegration_study/*/results.json``): a row per IMU rate
    and horizon; per domain of :data:`PHYSICS_DOMAINS` the rotation per sample, the median
    velocity error of Forster's and the accurate preintegration on point samples with the
    accurate method's gain, its position gain, and the velocity gain on averaged samples;
    "not run" where a domain or sampling has no file. Then a table per other study (e.g. the
    aggressive flight). Values 3 significant digits, gains integer percent."""
    studies = load_studies(root)
    if not studies:
        return "not run (no results/preintegration_study/<domain>_<sampling>/results.json)\n"
    d, h = PHYSICS_DOMAINS
    main = {k: v for k, v in studies.items() if k[0] in PHYSICS_DOMAINS}
    rows = []
    for rate, horizon in _grid(list(main.values())):
        row = {(dom, smp): _study_row(studies.get((dom, smp)), rate, horizon)
               for dom in PHYSICS_DOMAINS for smp in ("point", "average")}
        theta = {dom: _theta(row[dom, "point"] or row[dom, "average"]) for dom in PHYSICS_DOMAINS}
        rows.append([evaluation_io.format_stat(rate, digits=3),
                     evaluation_io.format_stat(horizon, digits=3),
                     f"{theta[d]} / {theta[h]}",
                     _vel(row[d, "point"]), _gain(row[d, "point"], "pos"),
                     _vel(row[h, "point"]), _gain(row[h, "point"], "pos"),
                     f"{_gain(row[d, 'average'], 'vel')} / {_gain(row[h, 'average'], 'vel')}"])
    parts = []
    if rows:
        header = ["rate (Hz)", "horizon (s)", f"θ/sample {d} / {h} (deg)",
                  f"{d} vel: Forster → accurate (m/s), gain", f"{d} pos gain",
                  f"{h} vel: Forster → accurate (m/s), gain", f"{h} pos gain",
                  f"averaged samples: vel gain {d} / {h}"]
        parts.append(evaluation_io.markdown_table(header, rows))
    for (domain, sampling), res in studies.items():
        if domain in PHYSICS_DOMAINS:
            continue
        other = [[evaluation_io.format_stat(r["rate_hz"], digits=3),
                  evaluation_io.format_stat(r["horizon_s"], digits=3), _theta(r), _vel(r),
                  _gain(r, "pos")] for r in res["rows"]]
        parts.append(f"The {domain} domain (`{res['domain']}`), {sampling} samples:\n\n"
                     + evaluation_io.markdown_table(
                         ["rate (Hz)", "horizon (s)", "θ/sample (deg)",
                          "vel: Forster → accurate (m/s), gain", "pos gain"], other))
    return ("\n".join(parts)
            + "\nMedian errors against the noise-free truth (lower is better); gain = (Forster "
              "− accurate) / Forster; point-sampled data unless the column says averaged. "
              "\"not run\": no results/preintegration_study/<domain>_<sampling>/results.json "
              "of that domain and sampling.\n")


# ------------------------------------------------------------------------- e2e study

#: Row names of the end-to-end study's models.
E2E_NAMES = {"forster": "PI-Net Forster", "accurate": "PI-Net accurate",
             "forster_e2e": "e2e Forster", "accurate_e2e": "e2e accurate"}
#: (domain, results dir) of the fixed-feature against end-to-end comparison.
E2E_STUDY = (("driving", "e2e_driving"), ("handheld", "e2e_handheld"))
#: The gyro study's rows: (data, model label, results dir, mode).
E2E_GYRO_ROWS = (
    ("handheld, point", "fixed features", "e2e_handheld", "accurate"),
    ("handheld, point", "e2e", "e2e_handheld", "accurate_e2e"),
    ("handheld, point", "e2e + rotation term", "e2e_rot_handheld", "accurate_e2e"),
    ("handheld, averaged", "fixed features", "e2e_avg_handheld", "accurate"),
    ("handheld, averaged", "e2e + rotation term", "e2e_rot_avg_handheld", "accurate_e2e"),
    ("driving, point", "fixed features", "e2e_driving", "accurate"),
    ("driving, point", "e2e", "e2e_driving", "accurate_e2e"),
    ("driving, point", "e2e + rotation term", "e2e_rot_driving", "accurate_e2e"),
    ("driving, averaged", "fixed features", "e2e_avg_driving", "accurate"),
    ("driving, averaged", "e2e + rotation term", "e2e_rot_avg_driving", "accurate_e2e"),
)
#: The whole-calibration study's rows: (domain, model label, results dir, mode).
E2E_FULL_ROWS = (
    ("handheld", "fixed features", "e2e_avg_handheld", "accurate"),
    ("handheld", "e2e Forster", "e2e_gn_avg_handheld", "forster_e2e"),
    ("handheld", "e2e accurate", "e2e_gn_avg_handheld", "accurate_e2e"),
    ("driving", "fixed features", "e2e_avg_driving", "accurate"),
    ("driving", "e2e Forster", "e2e_gn_avg_driving", "forster_e2e"),
    ("driving", "e2e accurate", "e2e_gn_avg_driving", "accurate_e2e"),
)


def _val_losses(dirs: Sequence[str]) -> str:
    """The best validation loss of each run dir, 3 decimals (losses above 0.1)."""
    def text(v):
        if v is None:
            return "n/a"
        return evaluation_io.format_stat(v, digits=max(1, 4 + int(np.floor(np.log10(abs(v))))),
                                         zeros=True)
    return ", ".join(text(reporting.best_val_loss(d)) for d in dirs)


def _per_seed(values: Sequence[float]) -> str:
    """Values of the seeds, 2 significant digits, 3 where two seeds would print alike."""
    texts = [evaluation_io.format_stat(v, digits=2) for v in values]
    if len(set(texts)) < len(texts):
        texts = [evaluation_io.format_stat(v, digits=3) for v in values]
    return ", ".join(texts)


def _range(values: Sequence[float], unit: str = "") -> str:
    """``lo–hi`` of the seeds' values (2 significant digits, trailing zeros kept; one value
    where both print alike; a shared power of ten below 1e-3), then ``unit``."""
    lo, hi = float(np.min(values)), float(np.max(values))
    scale = ""
    if 0 < hi < 1e-3:
        e = int(np.floor(np.log10(hi)))
        lo, hi, scale = lo / 10.0**e, hi / 10.0**e, f"e{e}"
    a, b = (evaluation_io.format_stat(v, digits=2, zeros=True) for v in (lo, hi))
    return (a if a == b else f"{a}–{b}") + scale + unit


def _relative(values: Sequence[float]) -> str:
    """Relative errors (fractions) as a percent range below 1, else as times."""
    v = np.asarray(values, np.float64)
    if v.max() < 1:
        return _range(100 * v, " %")
    return _range(v, "x")


def _calibrations(dirs: Sequence[str]) -> list[dict]:
    return [_load_json(os.path.join(d, "results.json")).get("calibration") or {} for d in dirs]


def _test_error(seeds: Sequence[Mapping], domain: str) -> str:
    if domain == "driving":
        return "t_rel " + evaluation_io.format_stat(reporting.seed_values(seeds, "t_rel"),
                                                    digits=3, zeros=True) + " %"
    return evaluation_io.format_stat(reporting.seed_values(seeds, "disp_err"), zeros=True) + " %"


def _device_error(root: str, name: str, sensor: str) -> str:
    """The planted device's ``||T - I||_F`` as the end-to-end runs of results dir ``name``
    (or of its end-to-end sibling) record it, in brackets."""
    for n in (name, name.replace("e2e_", "e2e_rot_", 1), name.replace("e2e_", "e2e_gn_", 1)):
        for mode in ("accurate_e2e", "forster_e2e"):
            for cal in _calibrations(seed_dirs(os.path.join(root, RESULTS, n), mode)):
                if cal.get("planted"):
                    v = cal["planted"]["device_matrix_minus_I_fro"][sensor]
                    return f"({evaluation_io.format_stat(v, digits=2, zeros=True)})"
    return "n/a"


def e2e_comparison(root: str) -> str:
    """Fixed-feature against end-to-end PI-Nets (``results/e2e_driving``,
    ``results/e2e_handheld``): per domain and model the paper's metrics and the ATE (average
    over the test sequences, mean ± std over seeds) and each seed's best validation loss."""
    rows = []
    for domain, name in E2E_STUDY:
        d = os.path.join(root, RESULTS, name)
        for mode, label in E2E_NAMES.items():
            dirs = seed_dirs(d, mode)
            if not dirs:
                rows.append([domain, label] + ["not run"] * 3)
                continue
            seeds = [_load_json(os.path.join(p, "results.json")) for p in dirs]
            val = {k: reporting.seed_values(seeds, k)
                   for k in ("t_rel", "r_rel", "disp_err", "ate")}
            if domain == "driving":
                err = (evaluation_io.format_stat(val["t_rel"], digits=3, zeros=True) + " / "
                       + evaluation_io.format_stat(val["r_rel"], digits=3, std_digits=1,
                                                   zeros=True))
            else:
                err = evaluation_io.format_stat(val["disp_err"], zeros=True)
            rows.append([domain, label, err,
                         evaluation_io.format_stat(val["ate"], digits=3, zeros=True),
                         _val_losses(dirs)])
    header = ["domain", "model", "t_rel (%) / r_rel (deg/m), or disp. err. (%)", "ATE (m)",
              "best val loss per seed"]
    return evaluation_io.markdown_table(header, rows)


def e2e_calibration(root: str) -> str:
    """The learned calibration of seed 0 of the end-to-end models of :func:`e2e_comparison`
    against the planted device (results.json → ``calibration``)."""
    rows = []
    for domain, name in E2E_STUDY:
        for mode in ("forster_e2e", "accurate_e2e"):
            label = E2E_NAMES[mode].removeprefix("e2e ") + " e2e"
            cal = _calibrations(seed_dirs(os.path.join(root, RESULTS, name), mode)[:1])
            if not cal or not cal[0].get("planted"):
                rows.append([domain, label] + ["not run"] * 5)
                continue
            cal = cal[0]
            p, dist = cal["planted"], cal["distance"]

            def two(v):
                return evaluation_io.format_stat(v, digits=2, zeros=True)
            rows.append([
                domain, label,
                f"{two(dist['gyro_matrix_minus_I_fro'])} / "
                f"{two(p['device_matrix_minus_I_fro']['gyro'])}",
                f"{two(dist['acc_matrix_minus_I_fro'])} / "
                f"{two(p['device_matrix_minus_I_fro']['acc'])}",
                f"{two(dist['gyro_bias_norm'])} / "
                f"{two(np.linalg.norm(p['calibration']['gyro_bias']))}",
                f"{two(dist['acc_bias_norm'])} / "
                f"{two(np.linalg.norm(p['calibration']['acc_bias']))}",
                f"{two(p['residual']['gyro_matrix_fro'])}, "
                f"{two(p['residual']['acc_matrix_fro'])}"])
    header = ["domain", "model", "‖M_g − I‖ learned / device ‖T_g − I‖",
              "‖M_a − I‖ learned / device", "‖b_g‖ learned / planted (rad/s)",
              "‖b_a‖ learned / planted (m/s²)", "residual ‖M_g T_g − I‖, ‖M_a T_a − I‖"]
    return evaluation_io.markdown_table(header, rows)


def e2e_gyro(root: str) -> str:
    """The gyro calibration with and without the rotation-consistency term, per data and
    model (:data:`E2E_GYRO_ROWS`): per seed the residual ``||M_g T_g − I||_F``, over seeds the
    range of the largest scale error and misalignment and of the bias error relative to the
    device's bias; the test error and each seed's best validation loss."""
    rows = []
    for data, label, name, mode in E2E_GYRO_ROWS:
        domain = data.split(",")[0]
        dirs = seed_dirs(os.path.join(root, RESULTS, name), mode)
        if not dirs:
            rows.append([data, label] + ["not run"] * 6)
            continue
        seeds = [_load_json(os.path.join(p, "results.json")) for p in dirs]
        tail = [_test_error(seeds, domain), _val_losses(dirs)]
        if mode.endswith("_e2e"):
            errs = [reporting.planted_errors(c, "gyro") for c in _calibrations(dirs)]
            rows.append([data, label, _per_seed([e["fro"] for e in errs]),
                         _range([100 * e["scale"] for e in errs], " %"),
                         _range([e["misalignment_deg"] for e in errs], "°"),
                         _range([e["bias_dev"] for e in errs]), *tail])
        else:
            rows.append([data, label, _device_error(root, name, "gyro"), "", "", "", *tail])
    header = ["data", "model", "gyro residual", "scale err. (max)", "misalignment (max)",
              "‖b_g − b‖ / ‖b‖", "test error", "best val loss per seed"]
    return evaluation_io.markdown_table(header, rows)


def e2e_full_calibration(root: str) -> str:
    """The whole calibration (both consistency terms, per-recording biases, Gauss-Newton),
    per domain and model (:data:`E2E_FULL_ROWS`): ranges over seeds of each sensor's
    ``||M T − I||_F``, scale error / misalignment and bias errors relative to the device's
    bias; the test error and each seed's best validation loss."""
    rows = []
    for domain, label, name, mode in E2E_FULL_ROWS:
        dirs = seed_dirs(os.path.join(root, RESULTS, name), mode)
        if not dirs:
            rows.append([domain, label] + ["not run"] * 8)
            continue
        seeds = [_load_json(os.path.join(p, "results.json")) for p in dirs]
        tail = [_test_error(seeds, domain), _val_losses(dirs)]
        if not mode.endswith("_e2e"):
            rows.append([domain, label, _device_error(root, name, "gyro"), "", "",
                         _device_error(root, name, "acc"), "", "", *tail])
            continue
        cells = []
        cals = _calibrations(dirs)
        for sensor in ("gyro", "acc"):
            errs = [reporting.planted_errors(c, sensor) for c in cals]
            cells += [_range([e["fro"] for e in errs]),
                      _range([100 * e["scale"] for e in errs], " %") + " / "
                      + _range([e["misalignment_deg"] for e in errs], "°")]
            data = ([e["bias_data"] for e in errs] if all(e["bias_data"] is not None
                                                          for e in errs) else None)
            bias = "n/a" if data is None else _relative(data)
            if sensor == "acc":
                bias += ", " + _relative([e["bias_dev"] for e in errs])
            cells.append(bias)
        rows.append([domain, label, *cells, *tail])
    header = ["domain", "model", "gyro ‖M T − I‖ (device)", "gyro scale / misalign.",
              "gyro ‖b − b_data‖", "acc ‖M T − I‖ (device)", "acc scale / misalign.",
              "acc ‖b − b_data‖, ‖b − b_dev‖", "test error", "best val loss per seed"]
    return evaluation_io.markdown_table(header, rows)


# ------------------------------------------------------------------------- figure


def figure_points(root: str) -> list[dict]:
    """One entry per pair of :data:`PAIRS` that has both its runs and its physics study:
    {domain, rate, sampling, metric, "forster": (feature error, model error), "accurate": ...};
    the model error is the mean over seeds of the main metric's average."""
    studies = load_studies(root)
    out = []
    for domain, rate, sampling, name, _ in PAIRS:
        d = os.path.join(root, RESULTS, name)
        study = studies.get((domain, sampling))
        fo, ac = load_seeds(d, "forster"), load_seeds(d, "accurate")
        if not (fo and ac and study):
            continue
        k = MAIN_METRIC[domain]
        pt = {"domain": domain, "rate": rate, "sampling": sampling, "metric": k}
        for method, seeds in (("forster", fo), ("accurate", ac)):
            vals = reporting.seed_values(seeds, k)
            pt[method] = (feature_error(study, rate, method), reporting.finite_mean(vals))
            pt[method + "_std"] = float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0
        if all(pt[m][0] is not None for m in ("forster", "accurate")):
            out.append(pt)
    return out


def write_figure(root: str, path: str | None = None) -> str:
    """``docs/figures/paired_feature_vs_model.png``: per domain a panel, the features' velocity
    error at 0.1 s (x, log) against the learned model's main metric (y), Forster (circle) and
    accurate (square) of one (rate, sampling) joined by a line. Returns the path."""
    path = path or os.path.join(root, FIGURE_DIR, FIGURE)
    pts = figure_points(root)
    fig = evaluation_io.new_figure((10, 4.2))
    for i, domain in enumerate(MAIN_METRIC):
        ax = fig.add_subplot(1, 2, i + 1)
        mine = [p for p in pts if p["domain"] == domain]
        for p in mine:
            style = "-" if p["sampling"] == "average" else ":"
            color = RATE_COLORS.get(p["rate"], "tab:gray")
            (fx, fy), (axx, ay) = p["forster"], p["accurate"]
            ax.plot([fx, axx], [fy, ay], style, lw=1.2, color=color,
                    label=f"{p['rate']} Hz, {p['sampling']} samples")
            # error bars: the sample std over seeds of the model's error
            ax.errorbar([fx], [fy], yerr=[p["forster_std"]], fmt="o", color=color, mfc="white",
                        ms=7, capsize=3, lw=0.8)
            ax.errorbar([axx], [ay], yerr=[p["accurate_std"]], fmt="s", color=color, ms=6,
                        capsize=3, lw=0.8)
        ax.set_xscale("log")
        ax.xaxis.set_major_locator(matplotlib.ticker.LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
        ax.xaxis.set_major_formatter(matplotlib.ticker.LogFormatterSciNotation(
            labelOnlyBase=False))
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlabel(f"feature error: median dv error over {FEATURE_HORIZON_S:g} s (m/s)")
        ax.set_ylabel(reporting.evaluation.METRIC_LABELS[MAIN_METRIC[domain]]
                      + " of the PI-Net (lower is better)")
        ax.set_title(f"{domain}: ○ Forster, ■ accurate (bars: ±1 std over seeds)" if mine
                     else f"{domain}: not run",
                     fontsize=9)
        ax.grid(True, alpha=0.3)
        if mine:
            ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    evaluation_io.save_figure(fig, path)
    return path


def figure_region(root: str) -> str:
    pts = figure_points(root)
    have = ", ".join(f"{p['domain']} {p['rate']} Hz {p['sampling']}" for p in pts) or "none yet"
    return (f"![feature error against the learned model's error](figures/{FIGURE})\n\n"
            f"Pairs with both runs and a physics study: {have} "
            "(`python -m experiments.tables --figures`).\n")


#: The filter study's summaries (``python -m experiments.filter_study``), under the root.
FILTER_STUDY = os.path.join(RESULTS, "filter_study")
#: The filter study's variants as the table names them.
FILTER_VARIANT_LABELS = {"fixed": "no head (fixed Σ), geodesic loss",
                         "head_geodesic": "head, geodesic loss", "head_nll": "head, NLL loss"}


def filter_study_summaries(root: str) -> dict[tuple[str, str], list[dict]]:
    """{(domain, variant): the summaries of its seeds, by seed} under ``<root>/results/
    filter_study/<domain>/<variant>_seed<k>/summary.json``."""
    out: dict[tuple[str, str], list[dict]] = {}
    pattern = os.path.join(root, FILTER_STUDY, "*", "*_seed*", "summary.json")
    for path in sorted(glob.glob(pattern)):
        s = _load_json(path)
        out.setdefault((s["domain"], s["variant"]), []).append(s)
    for runs in out.values():
        runs.sort(key=lambda s: int(s["seed"]))
    return out


def filter_study_table(root: str) -> str:
    """The filter study (``docs/filter.md``): per synthetic domain the IMU alone and standing
    still (the same for every variant: one value per seed), then per variant the chained
    network and the filter; ATE, RTE 60 s and NEES (the filter's and the IMU alone's: of the
    poses; the network's: of its steps under the Σ the filter used), the average over the
    test sequences, mean ± std over the seeds."""
    from experiments import filter_study

    runs = filter_study_summaries(root)
    header = ["domain", "variant", "trajectory", "ATE (m)", "RTE 60 s (m)",
              "NEES (poses; network: steps)", "seeds"]
    rows = []

    def cells(summaries, row, nees_key=None):
        val = {k: [s["average"][row].get(k) for s in summaries] for k in ("ate", "rte_60s")}
        nees = ([s.get(nees_key) for s in summaries] if nees_key else
                [s["average"][row].get("nees") for s in summaries])
        return [evaluation_io.format_stat(val["ate"], digits=3),
                evaluation_io.format_stat(val["rte_60s"], digits=3),
                evaluation_io.format_stat(nees, digits=3), str(len(summaries))]

    for domain in filter_study.DOMAINS:
        mine = [runs[(domain, v)] for v in filter_study.VARIANTS if (domain, v) in runs]
        if not mine:
            rows.append([domain, "all", "not run", *["n/a"] * 3, "0"])
            continue
        by_seed = {int(s["seed"]): s for group in mine for s in group}
        shared = [by_seed[k] for k in sorted(by_seed)]
        for row in ("IMU alone", "standing still"):
            rows.append([domain, "any", row, *cells(shared, row)])
        for variant in filter_study.VARIANTS:
            label = FILTER_VARIANT_LABELS[variant]
            group = runs.get((domain, variant))
            if not group:
                rows.append([domain, label, "not run", *["n/a"] * 3, "0"])
                continue
            rows.append([domain, label, "network (chained)",
                         *cells(group, "network (chained)", "step_nees")])
            rows.append([domain, label, "filter", *cells(group, "filter")])
    return evaluation_io.markdown_table(header, rows)


def filter_study_recordings_table(root: str) -> str:
    """The filter study on the recordings folder (``docs/filter.md``, the domain
    ``recordings`` of ``experiments.filter_study``): the rows and columns of
    :func:`filter_study_table` without the domain column."""
    from experiments import filter_study

    runs = filter_study_summaries(root)
    header = ["variant", "trajectory", "ATE (m)", "RTE 60 s (m)",
              "NEES (poses; network: steps)", "seeds"]

    def cells(summaries, row, nees_key=None):
        vals = [[s["average"][row].get(k) for s in summaries] for k in ("ate", "rte_60s")]
        vals.append([s.get(nees_key) for s in summaries] if nees_key else
                    [s["average"][row].get("nees") for s in summaries])
        return [*(evaluation_io.format_stat(v, digits=3) for v in vals), str(len(summaries))]

    domain = filter_study.RECORDINGS
    mine = [runs[(domain, v)] for v in filter_study.VARIANTS if (domain, v) in runs]
    if not mine:
        return evaluation_io.markdown_table(header, [["all", "not run", *["n/a"] * 3, "0"]])
    by_seed = {int(s["seed"]): s for group in mine for s in group}
    shared = [by_seed[k] for k in sorted(by_seed)]
    rows = [["any", row, *cells(shared, row)] for row in ("IMU alone", "standing still")]
    for variant in filter_study.VARIANTS:
        label, group = FILTER_VARIANT_LABELS[variant], runs.get((domain, variant))
        if not group:
            rows.append([label, "not run", *["n/a"] * 3, "0"])
            continue
        rows.append([label, "network (chained)", *cells(group, "network (chained)", "step_nees")])
        rows.append([label, "filter", *cells(group, "filter")])
    return evaluation_io.markdown_table(header, rows)


#: The transfer study's figure (docs/pretrained.md).
TRANSFER_FIGURE = "transfer_study.png"
#: The training arms of the transfer study as the tables name them.
TRANSFER_ARMS = {"finetune": "fine-tuned from general", "scratch": "from scratch",
                 "finetune_handheld": "fine-tuned from handheld",
                 "finetune_as_scratch": "from general's weights, scratch recipe",
                 "finetune_handheld_data": "from handheld's weights, scratch recipe"}
#: The fine-tuned arms, each compared seed by seed with ``scratch``: kind -> the row's label.
TRANSFER_WINS = {"finetune": "fine-tuned from general better",
                 "finetune_handheld": "fine-tuned from handheld better",
                 "finetune_as_scratch": "from general's weights, scratch recipe, better",
                 "finetune_handheld_data": "from handheld's weights, scratch recipe, better"}
#: The columns of the transfer study's tables: (label, where in a summary, metric), lower is
#: better for each; ``metrics`` are experiments.evaluate --data's averages, ``filter`` the
#: filter row of the filter comparison.
TRANSFER_COLUMNS = (("disp. err. (%)", "metrics", "disp_err"), ("ATE (m)", "metrics", "ate"),
                    ("RTE 60 s (m)", "metrics", "rte_60s"),
                    ("filter: ATE (m)", "filter", "ate"),
                    ("filter: RTE 60 s (m)", "filter", "rte_60s"))


def transfer_value(summary: Mapping, where: str, metric: str) -> float | None:
    """One number of a transfer-study summary: ``metrics`` (without the filter) or the
    filter comparison's row ``where`` ("filter", "IMU alone", ...)."""
    if where == "metrics":
        return summary["metrics"].get(metric)
    return summary["filter"]["average"].get(where, {}).get(metric)


def transfer_study_summaries(root: str, domain: str = "test") -> dict:
    """{"zeroshot": {model: summary}, each arm of :data:`TRANSFER_ARMS`: {(minutes, seed):
    summary}}
    from ``<root>/<results>/<kind>/<name>/summary.json``, ``results`` the default results
    folder of the transfer study's ``domain`` (``experiments.transfer_study.DOMAINS``:
    ``results/transfer_study`` for the test domain, ``results/transfer_study_dev``, ...)."""
    from experiments import transfer_study

    out: dict = {"zeroshot": {}, **{kind: {} for kind in TRANSFER_ARMS}}
    pattern = os.path.join(root, transfer_study.DOMAINS[domain]["results"], "*", "*",
                           "summary.json")
    for path in sorted(glob.glob(pattern)):
        s = _load_json(path)
        if s["kind"] == "zeroshot":
            out["zeroshot"][s["model"]] = s
        elif s["kind"] in TRANSFER_ARMS:
            out[s["kind"]][(int(s["minutes"]), int(s["seed"]))] = s
    return out


def transfer_zeroshot_table(root: str, domain: str = "test") -> str:
    """Each shipped model zero-shot on the held-out domain's test recordings, without and with
    the filter (the average over the recordings), then the IMU alone and standing still (the
    same for every model). ``domain``: the transfer study's domain."""
    from experiments import transfer_study

    runs = transfer_study_summaries(root, domain)["zeroshot"]
    header = ["model", *(c[0] for c in TRANSFER_COLUMNS)]
    rows = []
    for model in transfer_study.MODELS:
        s = runs.get(model)
        rows.append([f"`{model}`", *("not run" if s is None else evaluation_io.format_stat(
            transfer_value(s, where, k), digits=3) for _, where, k in TRANSFER_COLUMNS)])
    if runs:
        any_run = runs[sorted(runs)[0]]
        for row in ("IMU alone", "standing still"):
            cells = ["n/a"] * 3 + [evaluation_io.format_stat(transfer_value(any_run, row, k),
                                                             digits=3)
                                   for k in ("ate", "rte_60s")]
            rows.append([f"({row})", *cells])
    return evaluation_io.markdown_table(header, rows)


def transfer_wins(finetune: Mapping, scratch: Mapping, minutes: int, where: str,
                  metric: str) -> tuple[int, int]:
    """(seeds where the fine-tuned run's value is lower than the scratch run's, seeds with
    both) at ``minutes``."""
    wins = both = 0
    for (m, k), s in finetune.items():
        if m != minutes or (m, k) not in scratch:
            continue
        a, b = transfer_value(s, where, metric), transfer_value(scratch[(m, k)], where, metric)
        if a is None or b is None or not (np.isfinite(a) and np.isfinite(b)):
            continue
        both += 1
        wins += int(a < b)
    return wins, both


def transfer_finetune_table(root: str, domain: str = "test") -> str:
    """Each pretrained start (:data:`TRANSFER_ARMS`) against from scratch per minutes
    of held-out training data: mean ± std over the seeds of each metric without and with the
    filter, then per fine-tuned arm and metric the seeds on which it is better (lower) than
    the scratch run of the same seed, out of the seeds with both (an arm not run at all is
    left out). ``domain``: the transfer study's domain (its test domain, a development
    domain, ...)."""
    runs = transfer_study_summaries(root, domain)
    header = ["minutes", "training", *(c[0] for c in TRANSFER_COLUMNS), "seeds"]
    rows = []
    sizes = sorted({m for kind in TRANSFER_ARMS for m, _ in runs[kind]})
    arms = [kind for kind in TRANSFER_ARMS if runs[kind]]  # those run at all
    for m in sizes:
        for kind in arms:
            mine = [s for (mm, _), s in sorted(runs[kind].items()) if mm == m]
            rows.append([str(m), TRANSFER_ARMS[kind], *(evaluation_io.format_stat(
                [transfer_value(s, where, k) for s in mine], digits=3)
                for _, where, k in TRANSFER_COLUMNS), str(len(mine))])
        for kind, label in TRANSFER_WINS.items():
            if kind not in arms:
                continue
            wins = [transfer_wins(runs[kind], runs["scratch"], m, where, k)
                    for _, where, k in TRANSFER_COLUMNS]
            rows.append([str(m), label, *(f"{w}/{n}" for w, n in wins),
                         str(max(n for _, n in wins))])
    if not sizes:
        rows.append(["-", "not run", *["n/a"] * len(TRANSFER_COLUMNS), "0"])
    return evaluation_io.markdown_table(header, rows)


def transfer_dev_region(root: str, domain: str = "dev") -> str:
    """A development domain's table (:func:`transfer_finetune_table` of ``domain``, ``dev``
    or ``within_dev``) and the arm its rule chooses
    (:func:`experiments.transfer_study.choose`)."""
    from experiments import transfer_study

    runs = transfer_study_summaries(root, domain)
    chosen, score = transfer_study.choose({k: v for k, v in runs.items() if v})
    lines = [transfer_finetune_table(root, domain).rstrip("\n"), ""]
    for kind, (wins, n, mean) in score.items():
        lines.append(f"- {TRANSFER_ARMS[kind]}: better than scratch on {wins} of {n} "
                     f"(size, seed) pairs, mean displacement error {mean:.1f} %")
    lines.append(f"\nChosen by the rule: **{TRANSFER_ARMS[chosen]}**." if chosen else
                 "\nNo pretrained arm run on the development domain.")
    return "\n".join(lines) + "\n"


def write_transfer_figure(root: str, path: str | None = None) -> str:
    """``docs/figures/transfer_study.png``: the displacement error (left) and the filter's
    ATE (right) against the minutes of held-out training data, per arm (fine-tuned from
    general, from scratch, fine-tuned from handheld):
    each seed a point, the mean over seeds a line; the zero-shot ``general`` model a dashed
    line. Returns the path."""
    path = path or os.path.join(root, FIGURE_DIR, TRANSFER_FIGURE)
    runs = transfer_study_summaries(root)
    fig = evaluation_io.new_figure((10, 4.2))
    panels = (("metrics", "disp_err", "displacement error (%), no filter"),
              ("filter", "ate", "ATE with the filter (m)"))
    colors = {"finetune": "tab:blue", "scratch": "tab:orange", "finetune_handheld": "tab:green",
              "finetune_as_scratch": "tab:purple", "finetune_handheld_data": "tab:red"}
    shift = {"finetune": 0.9, "scratch": 1.0, "finetune_handheld": 1.1,
             "finetune_as_scratch": 0.95, "finetune_handheld_data": 1.05}  # side by side
    for i, (where, metric, label) in enumerate(panels):
        ax = fig.add_subplot(1, 2, i + 1)
        for kind, name in TRANSFER_ARMS.items():
            pts = sorted((m, k, transfer_value(s, where, metric))
                         for (m, k), s in runs[kind].items())
            if not pts:
                continue
            sizes = sorted({m for m, _, _ in pts})
            ax.scatter([m * shift[kind] for m, _, _ in pts], [v for _, _, v in pts], s=22,
                       color=colors[kind], alpha=0.7, label=f"{name}: seeds")
            ax.plot(sizes, [float(np.mean([v for mm, _, v in pts if mm == m])) for m in sizes],
                    "-", color=colors[kind], lw=1.5, label=f"{name}: mean")
        zero = runs["zeroshot"].get("general")
        if zero is not None:
            ax.axhline(transfer_value(zero, where, metric), ls="--", color="tab:gray", lw=1,
                       label="general, zero-shot")
        ax.set_xscale("log")
        ax.set_xlim(0.8, 25)
        ax.set_xticks([1, 5, 20])
        ax.xaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlabel("minutes of held-out training recordings")
        ax.set_ylabel(label + " (lower is better)")
        ax.set_title(f"held-out domain, test recordings: {label}", fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    evaluation_io.save_figure(fig, path)
    return path


def transfer_figure_region(root: str) -> str:
    runs = transfer_study_summaries(root)
    n = sum(len(runs[kind]) for kind in TRANSFER_ARMS)
    return (f"![error against minutes of held-out data, fine-tuned and from scratch]"
            f"(figures/{TRANSFER_FIGURE})\n\n"
            f"From the {n} training runs' summaries (`python -m experiments.tables "
            "--figures`).\n")


#: The generated regions: name -> builder(repository root) -> markdown.
REGIONS: dict[str, Callable[[str], str]] = {
    "headline_driving": headline_driving,
    "headline_handheld": headline_handheld,
    "learning_comparison": learning_table,
    "paired_analysis": paired_table,
    "feature_swap": feature_swap_table,
    "feature_vs_model_figure": figure_region,
    "physics_study": physics_table,
    "e2e_study_1": e2e_comparison,
    "e2e_study_2": e2e_calibration,
    "e2e_study_3": e2e_gyro,
    "e2e_study_4": e2e_full_calibration,
    "filter_study": filter_study_table,
    "filter_study_recordings": filter_study_recordings_table,
    "transfer_zeroshot": transfer_zeroshot_table,
    "transfer_finetune": transfer_finetune_table,
    "transfer_dev": transfer_dev_region,
    "transfer_within_dev": functools.partial(transfer_dev_region, domain="within_dev"),
    "transfer_within_zeroshot": functools.partial(transfer_zeroshot_table, domain="within"),
    "transfer_within": functools.partial(transfer_finetune_table, domain="within"),
    "transfer_figure": transfer_figure_region,
}


# ------------------------------------------------------------------------- regions


def regions_in(text: str) -> dict[str, str]:
    """{name: body} of the generated regions of a markdown text."""
    return {m["name"]: m["body"] for m in _MARKER.finditer(text)}


def fill(text: str, bodies: Mapping[str, str]) -> str:
    """``text`` with the body of each generated region named in ``bodies`` replaced; the
    others (and everything outside the markers) unchanged."""
    def repl(m):
        name = m["name"]
        if name not in bodies:
            return m[0]
        body = bodies[name] if bodies[name].endswith("\n") else bodies[name] + "\n"
        return f"<!-- generated:{name} -->\n{body}<!-- /generated:{name} -->"

    return _MARKER.sub(repl, text)


def markdown_files(root: str) -> list[str]:
    """README.md and docs/*.md (those present) of the repository at ``root``."""
    files = [os.path.join(root, "README.md")] + sorted(
        glob.glob(os.path.join(root, "docs", "**", "*.md"), recursive=True))
    return [f for f in files if os.path.isfile(f)]


def update(files: Sequence[str], bodies: Mapping[str, str], *, check: bool,
           out=sys.stdout) -> int:
    """Rewrites (or under ``check`` compares) the generated regions of ``files``.

    Returns:
      0 when every region is up to date (or was rewritten); under ``check`` 1 when a region
      differs from ``bodies`` (its diff printed) or a region of ``bodies`` is in no file.
    """
    status, seen = 0, set()
    for path in files:
        with open(path, encoding="utf-8") as f:
            text = f.read()
        present = regions_in(text)
        for name in present:
            if name not in bodies and name not in OTHER_REGIONS:
                print(f"warning: {path}: region {name!r} is not one this command builds "
                      f"({', '.join(bodies)})", file=out)
        seen |= set(present)
        new = fill(text, bodies)
        if new == text:
            continue
        if check:
            status = 1
            out.writelines(difflib.unified_diff(text.splitlines(True), new.splitlines(True),
                                                path, path + " (from the summaries)"))
        else:
            with open(path, "w", encoding="utf-8") as f:
                f.write(new)
            print(f"updated {path}", file=out)
    for name in bodies:
        if name not in seen:
            print(f"{'error' if check else 'warning'}: no file has the region {name!r} "
                  f"(<!-- generated:{name} --> ... <!-- /generated:{name} -->)", file=out)
            status = 1 if check else status
    return status


def build(root: str = ROOT) -> dict[str, str]:
    """{region name: markdown} built from ``<root>/results``."""
    return {name: fn(root) for name, fn in REGIONS.items()}


def main(argv: Sequence[str] | None = None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="python -m experiments.tables",
                                description=__doc__.split("\n")[0])
    p.add_argument("--check", action="store_true",
                   help="compare instead of writing; exit 1 with a diff when a region differs")
    p.add_argument("--figures", action="store_true",
                   help=f"also write {FIGURE_DIR}/{FIGURE} and {FIGURE_DIR}/{TRANSFER_FIGURE}")
    p.add_argument("--root", default=ROOT, help="repository root (default: this checkout)")
    args = p.parse_args(argv)
    try:
        bodies = build(args.root)
        if args.figures and not args.check:
            print(f"wrote {write_figure(args.root)}")
            print(f"wrote {write_transfer_figure(args.root)}")
        return update(markdown_files(args.root), bodies, check=args.check)
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
