"""The sweep summary: its statistics, and every job listed, the failed ones as failed."""

import csv
import json
import re

import numpy as np
import pytest
import yaml

from migration.summarize import bootstrap_ci, iqm, main, summarize


def test_iqm_is_the_mean_of_the_middle_half():
    assert iqm(np.array([4.0, 1.0, 3.0, 2.0])) == pytest.approx(2.5)  # (2 + 3) / 2
    # one wild seed of eight does not move it: the two lowest and highest are cut
    assert iqm(np.array([1, 2, 3, 4, 5, 6, 7, 1000.0])) == pytest.approx(4.5)
    assert iqm(np.array([0.3, 0.1, 0.2])) == pytest.approx(0.2)  # three: int(0.75) = 0 cut
    rows = np.array([[1.0, 2.0, 3.0, 4.0], [10.0, 0.0, 0.0, 0.0]])
    np.testing.assert_allclose(iqm(rows, axis=-1), [2.5, 0.0])


def test_bootstrap_interval_is_seeded_and_brackets_the_statistic():
    values = np.array([0.12, 0.18, 0.2, 0.25, 0.9])
    low, high = bootstrap_ci(values, iqm)
    assert (low, high) == bootstrap_ci(values, iqm)  # the same interval every time
    assert values.min() <= low <= iqm(values) <= high <= values.max()
    assert low < high
    spread = np.random.default_rng(0).random(20)
    assert bootstrap_ci(spread, np.mean, seed=1) != bootstrap_ci(spread, np.mean, seed=2)


def write_job(sweep, number, overrides, metrics=None, failed=None):
    job = sweep / str(number)
    (job / ".hydra").mkdir(parents=True)
    (job / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(overrides))
    if metrics is not None:
        (job / "eval").mkdir()
        (job / "eval" / "metrics.json").write_text(json.dumps(metrics))
    if failed is not None:
        (job / "failed.json").write_text(json.dumps({"error": failed, "type": "ConfigError"}))


def metrics(ratio):
    return {
        "success_rate": 1.0,
        "arrival_time": 11.0,
        "E_propel_smart": ratio * 0.5,
        "E_propel_naive": 0.5,
        "energy_ratio": ratio,
        "energy_ratio_median": ratio,
        "angle_correlation": 0.6,
        "angle_correlation_circular": 0.5,
        "checkpoint": "best.pt",
    }


@pytest.fixture
def sweep_with_failures(tmp_path):
    """Six jobs of flow.A x seed (as Hydra's basic sweeper numbers them): two that finished,
    one that failed (failed.json), one that left no metrics and two that left no folder."""
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    multirun = {
        "hydra": {
            "sweeper": {"params": {"flow.A": "0.05,0.12", "seed": "0,1,2"}},
            "overrides": {"task": ["+experiment=vary_A", "train.total_frames=1000"]},
        }
    }
    (sweep / "multirun.yaml").write_text(yaml.safe_dump(multirun))
    common = ["+experiment=vary_A", "train.total_frames=1000"]
    write_job(sweep, 0, ["flow.A=0.05", "seed=0", *common], metrics(0.1))
    write_job(sweep, 1, ["flow.A=0.05", "seed=1", *common], metrics(0.3))
    write_job(sweep, 2, ["flow.A=0.05", "seed=2", *common], failed="seed=-1 is not allowed")
    write_job(sweep, 3, ["flow.A=0.12", "seed=0", *common])  # killed before its evaluation
    return sweep


def read_csv(path):
    with open(path, newline="") as file:
        return list(csv.DictReader(file))


def test_a_summary_lists_every_job_and_the_failed_ones_as_failed(sweep_with_failures):
    summarize(sweep_with_failures, figures=False)
    rows = read_csv(sweep_with_failures / "summary.csv")
    assert [r["job"] for r in rows] == ["0", "1", "2", "3", "4", "5"]  # none dropped
    assert [r["status"] for r in rows] == ["ok", "ok", "failed", "failed", "failed", "failed"]
    assert [(r["flow.A"], r["seed"]) for r in rows] == [
        ("0.05", "0"), ("0.05", "1"), ("0.05", "2"), ("0.12", "0"), ("0.12", "1"), ("0.12", "2")
    ]  # fmt: skip
    assert rows[2]["note"] == "seed=-1 is not allowed"
    assert rows[3]["note"] == "no eval/metrics.json"
    assert rows[4]["note"] == "no job folder"
    assert float(rows[1]["energy_ratio"]) == pytest.approx(0.3)
    assert rows[2]["energy_ratio"] == ""

    groups = read_csv(sweep_with_failures / "summary_by_value.csv")
    assert [(g["flow.A"], g["jobs"], g["failed"]) for g in groups] == [
        ("0.05", "3", "1"),
        ("0.12", "3", "3"),
    ]
    assert float(groups[0]["energy_ratio_iqm"]) == pytest.approx(0.2)  # of 0.1 and 0.3
    assert float(groups[0]["energy_ratio_median"]) == pytest.approx(0.2)
    assert groups[1]["energy_ratio_iqm"] == ""  # no seed of A = 0.12 finished
    markdown = (sweep_with_failures / "summary.md").read_text()
    assert "6 jobs, 4 failed" in markdown
    assert len(re.findall(r"^\| \d \| failed \|", markdown, flags=re.MULTILINE)) == 4


def test_the_command_writes_the_tables_into_the_sweep_folder(sweep_with_failures, capsys):
    main([str(sweep_with_failures), "--no-figures"])
    printed = capsys.readouterr().out.split()
    names = ("summary.csv", "summary_by_value.csv", "summary.md")
    assert printed == [str(sweep_with_failures / name) for name in names]


def test_a_folder_without_a_sweep_is_refused(tmp_path):
    with pytest.raises(FileNotFoundError, match="no sweep"):
        summarize(tmp_path, figures=False)
