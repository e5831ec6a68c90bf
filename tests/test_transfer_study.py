"""The transfer study's data cutting, its idempotent skips and its tables (no training)."""

import json
import os

import numpy as np
import pytest

from experiments import tables, transfer_study
from pidio_jax.errors import UserError


def test_take_minutes_is_exact_by_hand():
    lengths = [3000, 2500, 4000]  # samples at 100 Hz: 30 s, 25 s, 40 s
    # 1 min = 6000 samples: 3000 + 2500 whole, then 500 of the third
    assert transfer_study.take_minutes(lengths, 1, 100) == [(0, 3000), (1, 2500), (2, 500)]
    # starting at the third recording: 4000 whole, then 2000 of the first (wrapping round)
    assert transfer_study.take_minutes(lengths, 1, 100, start=2) == [(2, 4000), (0, 2000)]
    # 0.5 min fits in the first recording, cut
    assert transfer_study.take_minutes(lengths, 0.5, 100, start=0) == [(0, 3000)]
    assert transfer_study.take_minutes(lengths, 0.25, 100, start=1) == [(1, 1500)]
    with pytest.raises(ValueError, match="hold 9500"):
        transfer_study.take_minutes(lengths, 2, 100)


def test_seed_starts_differ():
    assert [transfer_study.seed_start(k, 17, 3) for k in range(3)] == [0, 5, 11]


def _sequence(seconds=3.0, rate=100):
    from pidio_jax.data import synthetic

    return synthetic.simulate_sequence("handheld", seconds, rate_hz=rate, seed=0)


def test_cut_folder_holds_exactly_the_samples(tmp_path):
    from pidio_jax.data import tum

    seq = _sequence()
    piece = seq.slice(0, 120)
    assert piece.t.shape == (120,) and piece.gyro.shape == (120, 3)
    assert piece.rot.shape == (120, 3, 3)
    folder = str(tmp_path / "train_1min_seed0")
    mark = transfer_study.write_folder(folder, [("00_a", piece)], {"seed": 0})
    assert mark["samples"] == 120 and mark["recordings"] == [
        {"name": "00_a", "samples": 120, "seconds": 1.2}]
    assert os.path.isfile(transfer_study.mark_path(folder))
    assert sorted(os.listdir(folder)) == ["00_a.csv", "00_a.tum"]  # the mark is beside it
    t, gyro, acc, truth_t, pos, quat = tum.read_csv_tum(os.path.join(folder, "00_a.csv"))
    assert t.size == 120 and truth_t.size == 120
    np.testing.assert_allclose(gyro, piece.gyro, rtol=0, atol=1e-12)


def test_written_folder_is_reused(tmp_path):
    seq = _sequence()
    folder = str(tmp_path / "f")
    first = transfer_study.write_folder(folder, [("a", seq.slice(0, 100))], {})
    again = transfer_study.write_folder(folder, [("b", seq.slice(0, 50))], {})
    assert again == first and sorted(os.listdir(folder)) == ["a.csv", "a.tum"]


def test_prepare_data_reuses_written_folders(tmp_path, monkeypatch):
    root = str(tmp_path / "data")
    for name in ["test", *(transfer_study.train_folder_name(m, k) for m in (1, 5)
                           for k in range(2))]:
        os.makedirs(os.path.join(root, name))
        with open(transfer_study.mark_path(os.path.join(root, name)), "w") as f:
            json.dump({"recordings": []}, f)

    def generate(seed, randomize):
        raise AssertionError("generated again")

    monkeypatch.setattr(transfer_study, "held_out_sequences", generate)
    folders = transfer_study.prepare_data(root, (1, 5), 2)
    assert folders[(5, 1)] == os.path.join(root, "train_5min_seed1")
    with pytest.raises(AssertionError, match="generated again"):  # a size not written yet
        transfer_study.prepare_data(root, (1, 20), 2)


def test_folders_of_another_domain_are_refused(tmp_path, monkeypatch):
    # a workdir whose folders the test domain wrote is not reused for the development domain
    root = str(tmp_path / "data")
    os.makedirs(os.path.join(root, "test"))
    held_out = {"seed": transfer_study.HELD_OUT_SEED, "rate_hz": transfer_study.HELD_OUT_RATE_HZ,
                "size": transfer_study.HELD_OUT_SIZE,
                "randomize": transfer_study.HELD_OUT_RANDOMIZE}
    with open(transfer_study.mark_path(os.path.join(root, "test")), "w") as f:
        json.dump({"recordings": [], "held_out": held_out}, f)

    def generate(seed, randomize):
        raise AssertionError(f"generated seed {seed} motions {list(randomize['motions'])}")

    monkeypatch.setattr(transfer_study, "held_out_sequences", generate)
    with pytest.raises(UserError, match=f"data seed {transfer_study.HELD_OUT_SEED}, not "
                                        f"{transfer_study.DEV_SEED}"):
        transfer_study.prepare_data(root, (1,), 1, transfer_study.DEV_SEED)
    within = transfer_study.DOMAINS["within"]["randomize"]
    with pytest.raises(UserError, match="another data.randomize block"):
        transfer_study.prepare_data(root, (1,), 1, transfer_study.HELD_OUT_SEED, within)
    with pytest.raises(AssertionError, match=f"generated seed {transfer_study.HELD_OUT_SEED}"):
        transfer_study.prepare_data(root, (1,), 1)  # its own domain: the rest is generated


def test_the_development_domain_is_other_recordings_of_the_same_distribution():
    test = transfer_study.held_out_data_config()
    dev = transfer_study.held_out_data_config(transfer_study.DEV_SEED)
    assert (test.seed, dev.seed) == (transfer_study.HELD_OUT_SEED, transfer_study.DEV_SEED)
    assert test.seed != dev.seed
    test.seed = dev.seed
    assert test.to_dict() == dev.to_dict()
    # the pairs: each development domain shares its test domain's block, not its seed
    for a, b in (("test", "dev"), ("within", "within_dev")):
        da, db = transfer_study.DOMAINS[a], transfer_study.DOMAINS[b]
        assert da["randomize"] is db["randomize"] and da["seed"] != db["seed"]
    seeds = [d["seed"] for d in transfer_study.DOMAINS.values()]
    assert len(set(seeds)) == len(seeds) and 0 not in seeds  # 0: the shipped models' data


def test_the_within_domain_draws_from_the_pretraining_ranges():
    from experiments.configs import synthetic_general

    within = transfer_study.held_out_data_config(
        transfer_study.WITHIN_SEED, transfer_study.WITHIN_RANDOMIZE)
    general = synthetic_general.get_config("accurate").data
    assert tuple(within.randomize.motions) == ("handheld",)
    keep = dict(within.randomize.to_dict(), motions=None)
    assert keep == dict(general.randomize.to_dict(), motions=None)
    assert (within.rate_hz, within.seed) == (200, 13) and general.rate_hz == 100


def test_choose_by_hand():
    def run(disp):
        return {"metrics": {"disp_err": disp}}

    scratch = {(1, 0): run(80.0), (1, 1): run(90.0), (20, 0): run(60.0)}
    runs = {"scratch": scratch,
            # better on 2 of 3 pairs, mean 70
            "finetune": {(1, 0): run(70.0), (1, 1): run(80.0), (20, 0): run(60.0)},
            # better on 2 of 3, mean 65: wins the tie
            "finetune_as_scratch": {(1, 0): run(79.0), (1, 1): run(95.0), (20, 0): run(21.0)},
            # better on 1 of 1 (a pair without scratch is not counted)
            "finetune_handheld": {(1, 0): run(10.0), (5, 0): run(1.0)},
            "zeroshot": {"general": run(1.0)}}
    chosen, score = transfer_study.choose(runs)
    assert chosen == "finetune_as_scratch"
    assert score == {"finetune": (2, 3, 70.0), "finetune_as_scratch": (2, 3, 65.0),
                     "finetune_handheld": (1, 1, 10.0)}
    assert transfer_study.choose({"scratch": scratch}) == (None, {})


def test_the_development_table_reads_its_own_summaries_and_names_the_choice(tmp_path):
    _write(tmp_path, "scratch", "1min_seed0", _summary("scratch", 1, 0, 80.0, 5.0, 20.0))
    _write(tmp_path, "finetune", "1min_seed0", _summary("finetune", 1, 0, 90.0, 5.0, 20.0))
    dev = tmp_path / "results" / "transfer_study_dev"
    for kind, disp in (("scratch", 80.0), ("finetune_handheld_data", 70.0),
                       ("finetune", 85.0)):
        d = dev / kind / "1min_seed0"
        d.mkdir(parents=True)
        (d / "summary.json").write_text(json.dumps(
            {**_summary("finetune", 1, 0, disp, 5.0, 20.0), "kind": kind}))
    text = tables.transfer_dev_region(str(tmp_path))
    rows = _rows(text.split("\n\n")[0])
    assert rows[("1", "from handheld's weights, scratch recipe")][0] == "70"
    assert rows[("1", "fine-tuned from general")][0] == "85"  # not the test domain's 90
    assert rows[("1", "from handheld's weights, scratch recipe, better")][0] == "1/1"
    assert "Chosen by the rule: **from handheld's weights, scratch recipe**." in text
    assert "fine-tuned from general: better than scratch on 0 of 1" in text


def test_finished_runs_are_skipped(tmp_path):
    runs = transfer_study.plan(["zeroshot", "finetune", "scratch"], [1], 2, ["general"])
    assert [(k, n) for k, n, _ in runs] == [
        ("zeroshot", "general"), ("finetune", "1min_seed0"), ("scratch", "1min_seed0"),
        ("finetune", "1min_seed1"), ("scratch", "1min_seed1")]
    results = str(tmp_path / "results")
    path = transfer_study.summary_path(results, "finetune", "1min_seed1")
    os.makedirs(os.path.dirname(path))
    with open(path, "w") as f:
        f.write("{}")
    todo, done = transfer_study.pending(runs, results)
    assert [n for _, n, _ in done] == ["1min_seed1"]
    assert ("finetune", "1min_seed1") not in [(k, n) for k, n, _ in todo] and len(todo) == 4


def test_arms_differ_only_in_init_and_rate():
    diff = {k for k in set(transfer_study.FINETUNE) | set(transfer_study.SCRATCH)
            if transfer_study.FINETUNE.get(k) != transfer_study.SCRATCH.get(k)}
    assert diff == {"init_from", "optim.lr"}
    assert transfer_study.SCRATCH["optim.lr"] == 1e-3
    handheld = transfer_study.FINETUNE_HANDHELD
    assert {k for k in handheld if handheld[k] != transfer_study.FINETUNE[k]} == {"init_from"}
    for arm, source in ((transfer_study.FINETUNE_AS_SCRATCH, "pretrained:general"),
                        (transfer_study.FINETUNE_HANDHELD_DATA, "pretrained:handheld")):
        diff = {k for k in set(arm) | set(transfer_study.SCRATCH)
                if arm.get(k) != transfer_study.SCRATCH.get(k)}
        assert diff == {"init_from", "init_from_normalization"}
        assert (arm["init_from"], arm["init_from_normalization"]) == (source, "data")


def _summary(kind, minutes, seed, disp, ate, filter_ate, model=None):
    s = {"kind": kind, "metrics": {"disp_err": disp, "ate": ate, "rte_60s": 2 * ate},
         "filter": {"average": {"filter": {"ate": filter_ate, "rte_60s": 3 * filter_ate},
                                "IMU alone": {"ate": 900.0, "rte_60s": 800.0},
                                "standing still": {"ate": 7.0, "rte_60s": 9.0}}}}
    if kind == "zeroshot":
        return {**s, "model": model}
    return {**s, "minutes": minutes, "seed": seed}


def _write(root, kind, name, summary):
    d = root / "results" / "transfer_study" / kind / name
    d.mkdir(parents=True)
    (d / "summary.json").write_text(json.dumps(summary))


def _rows(text, keys=2):
    return {tuple(c.strip() for c in line.strip("|").split("|")[:keys]):
            [c.strip() for c in line.strip("|").split("|")[keys:]]
            for line in text.splitlines()[2:]}


def test_finetune_table_by_hand(tmp_path):
    # seed 0: fine-tuned better without the filter, worse with it; seed 1: better in both
    _write(tmp_path, "finetune", "1min_seed0", _summary("finetune", 1, 0, 40.0, 4.0, 30.0))
    _write(tmp_path, "finetune", "1min_seed1", _summary("finetune", 1, 1, 60.0, 6.0, 10.0))
    _write(tmp_path, "scratch", "1min_seed0", _summary("scratch", 1, 0, 80.0, 5.0, 20.0))
    _write(tmp_path, "scratch", "1min_seed1", _summary("scratch", 1, 1, 100.0, 7.0, 20.0))
    rows = _rows(tables.transfer_finetune_table(str(tmp_path)))
    # mean ± sample std of (40, 60): 50 ± 14 (14.14); ATE (4, 6): 5 ± 1.4
    assert rows[("1", "fine-tuned from general")] == [
        "50 ± 14", "5 ± 1.4", "10 ± 2.8", "20 ± 14", "60 ± 42", "2"]
    assert rows[("1", "from scratch")] == ["90 ± 14", "6 ± 1.4", "12 ± 2.8", "20 ± 0",
                                           "60 ± 0", "2"]
    assert rows[("1", "fine-tuned from general better")] == ["2/2", "2/2", "2/2", "1/2", "1/2",
                                                             "2"]
    assert ("1", "fine-tuned from handheld") not in rows  # an arm not run is left out


def test_zeroshot_table_by_hand(tmp_path):
    _write(tmp_path, "zeroshot", "general", _summary("zeroshot", None, None, 150.0, 8.5, 300.0,
                                                     model="general"))
    rows = _rows(tables.transfer_zeroshot_table(str(tmp_path)), keys=1)
    assert rows[("`general`",)] == ["150", "8.5", "17", "300", "900"]
    assert rows[("`handheld`",)] == ["not run"] * 5
    assert rows[("(IMU alone)",)] == ["n/a", "n/a", "n/a", "900", "800"]
    assert rows[("(standing still)",)] == ["n/a", "n/a", "n/a", "7", "9"]


def test_the_handheld_arm_is_compared_with_scratch_seed_by_seed(tmp_path):
    _write(tmp_path, "scratch", "1min_seed0", _summary("scratch", 1, 0, 80.0, 5.0, 20.0))
    _write(tmp_path, "scratch", "1min_seed1", _summary("scratch", 1, 1, 100.0, 7.0, 20.0))
    _write(tmp_path, "finetune_handheld", "1min_seed0",
           {**_summary("finetune", 1, 0, 70.0, 6.0, 10.0), "kind": "finetune_handheld"})
    rows = _rows(tables.transfer_finetune_table(str(tmp_path)))
    assert rows[("1", "fine-tuned from handheld")] == ["70", "6", "12", "10", "30", "1"]
    # seed 0 only: better in disp. err. and with the filter, worse in ATE and RTE
    assert rows[("1", "fine-tuned from handheld better")] == ["1/1", "0/1", "0/1", "1/1", "1/1",
                                                              "1"]
    assert ("1", "fine-tuned from general better") not in rows


def test_the_within_tables_read_the_within_summaries(tmp_path):
    _write(tmp_path, "scratch", "1min_seed0", _summary("scratch", 1, 0, 80.0, 5.0, 20.0))
    _write(tmp_path, "zeroshot", "general", _summary("zeroshot", None, None, 150.0, 8.5, 300.0,
                                                     model="general"))
    within = tmp_path / "results" / "transfer_study_within"
    for kind, name, s in (("scratch", "1min_seed0", _summary("scratch", 1, 0, 40.0, 5.0, 20.0)),
                          ("zeroshot", "general", _summary("zeroshot", None, None, 55.0, 4.0,
                                                           30.0, model="general"))):
        d = within / kind / name
        d.mkdir(parents=True)
        (d / "summary.json").write_text(json.dumps(s))
    rows = _rows(tables.REGIONS["transfer_within"](str(tmp_path)))
    assert rows[("1", "from scratch")][0] == "40"  # not the test domain's 80
    rows = _rows(tables.REGIONS["transfer_within_zeroshot"](str(tmp_path)), keys=1)
    assert rows[("`general`",)][:2] == ["55", "4"]
    text = tables.REGIONS["transfer_within_dev"](str(tmp_path))
    assert "not run" in text and "No pretrained arm run" in text
