"""The sweep summary: its statistics, and every job listed, the failed ones as failed."""

import csv
import json
import re

import numpy as np
import pytest
import yaml

from migration.summarize import bootstrap_ci, by_value_panels, iqm, main, summarize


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
    # one key over two values: two arms, compared (none of A = 0.12 finished)
    names = ("summary.csv", "summary_by_value.csv", "summary_difference.csv", "summary.md")
    assert printed == [str(sweep_with_failures / name) for name in names]


def write_episodes(job_folder, returns):
    """An episodes.csv of episodes released at the start, ending 100 frames apart."""
    lines = ["frame,return,outcome,released_at_start"]
    lines += [f"{100 * (i + 1)},{r},arrived,1" for i, r in enumerate(returns)]
    (job_folder / "episodes.csv").write_text("\n".join(lines) + "\n")


def test_two_arms_are_compared_with_a_bootstrap_interval_of_the_difference(tmp_path):
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    params = {"env.observe_temperature": "false,true", "seed": "0,1,2,3,4,5,6,7"}
    (sweep / "multirun.yaml").write_text(yaml.safe_dump({"hydra": {"sweeper": {"params": params}}}))
    rng = np.random.default_rng(0)
    for job in range(16):
        arm, seed = divmod(job, 8)
        observed = ["false", "true"][arm]
        result = {**metrics(0.3 - 0.1 * arm + 0.01 * rng.standard_normal()), "success_rate": 1.0}
        write_job(sweep, job, [f"env.observe_temperature={observed}", f"seed={seed}"], result)
        # the returns climb alike in both arms: no difference at any frame
        write_episodes(sweep / str(job), np.linspace(-5, 20, 400) + rng.standard_normal(400))
    summarize(sweep, figures=False)
    rows = {r["metric"]: r for r in read_csv(sweep / "summary_difference.csv")}
    assert list(rows) == [
        "success_rate", "energy_ratio_median",
        "return_at_10000_frames", "return_at_20000_frames", "return_at_40000_frames",
    ]  # fmt: skip
    ratio = rows["energy_ratio_median"]
    assert (ratio["first"], ratio["second"]) == (
        "env.observe_temperature=false",
        "env.observe_temperature=true",
    )
    assert (ratio["first_seeds"], ratio["second_seeds"]) == ("8", "8")
    assert float(ratio["difference"]) == pytest.approx(-0.1, abs=0.01)
    assert float(ratio["ci_low"]) < float(ratio["difference"]) < float(ratio["ci_high"]) < 0
    assert ratio["excludes_zero"] == "True"
    assert float(rows["success_rate"]["difference"]) == 0.0
    late = rows["return_at_40000_frames"]
    last_hundred = np.linspace(-5, 20, 400)[-100:].mean()  # the mean of the last 100 episodes
    assert float(late["first_mean"]) == pytest.approx(last_hundred, abs=0.5)
    assert late["excludes_zero"] == "False"
    markdown = (sweep / "summary.md").read_text()
    assert "## Difference between the arms" in markdown
    assert "energy_ratio_median: env.observe_temperature=true less" in markdown


def test_a_folder_without_a_sweep_is_refused(tmp_path):
    with pytest.raises(FileNotFoundError, match="no sweep"):
        summarize(tmp_path, figures=False)


# ------------------------------------------------------------------ a sweep received
DAMAGED = {
    "metrics not JSON": ("eval/metrics.json", '{"success_rate": 1.0', "metrics.json is damaged"),
    "metrics a list": ("eval/metrics.json", "[1, 2]", "not a mapping of metrics"),
    "metrics without success": ("eval/metrics.json", '{"energy_ratio": 0.2}', "no success_rate"),
    "metrics of a wrong type": (
        "eval/metrics.json",
        '{"success_rate": 1.0, "energy_ratio": "abc"}',
        "energy_ratio='abc' is not a number",
    ),
    "metrics with NaN": ("eval/metrics.json", '{"success_rate": NaN}', "metrics.json is damaged"),
    "metrics beyond a share": ("eval/metrics.json", '{"success_rate": 7}', "is not a share"),
    "metrics of another checkpoint": (
        "eval/metrics.json",
        '{"success_rate": 1.0, "checkpoint": "../../x.pt"}',
        "checkpoint='../../x.pt' is not one of",
    ),
    "evaluations row": ("evaluations.csv", "frames,updates\n12,abc\n", "damaged at line 2"),
    "evaluations extra cell": ("evaluations.csv", "frames,solved\n12,True,9\n", "damaged at line"),
    "failed not JSON": ("failed.json", "{oops", "failed.json is damaged"),
    "failed without error": ("failed.json", '{"type": "ConfigError"}', "no error message"),
    "failed error a number": ("failed.json", '{"error": 3}', "no error message"),
    "overrides not YAML": (".hydra/overrides.yaml", "- [unclosed", "overrides.yaml is damaged"),
    "overrides a mapping": (".hydra/overrides.yaml", "seed: 1\n", "not a list of overrides"),
    "overrides unparsable": (".hydra/overrides.yaml", "- 'seed=[1,'\n", "overrides.yaml is"),
    "overrides a sweep": (".hydra/overrides.yaml", "- seed=1,2\n", "hold no sweep ['seed=1,2']"),
}


@pytest.mark.parametrize("name", list(DAMAGED))
def test_a_job_with_a_damaged_file_is_listed_as_failed_and_the_rest_summarized(
    sweep_with_failures, name, capsys
):
    relative, text, reason = DAMAGED[name]
    job = sweep_with_failures / "1"
    if relative == "failed.json":
        (job / "eval" / "metrics.json").unlink()
    (job / relative).write_text(text)
    main([str(sweep_with_failures), "--no-figures"])
    rows = read_csv(sweep_with_failures / "summary.csv")
    assert [r["status"] for r in rows] == ["ok", "failed", "failed", "failed", "failed", "failed"]
    assert reason in rows[1]["note"] and "\n" not in rows[1]["note"]
    assert str(job) not in rows[1]["note"]  # named within the job's folder
    assert float(rows[0]["energy_ratio"]) == pytest.approx(0.1)
    assert "6 jobs, 5 failed" in (sweep_with_failures / "summary.md").read_text()
    assert capsys.readouterr().err == ""


def test_nothing_a_sweep_holds_is_resolved_into_its_summary(tmp_path, monkeypatch):
    """A ``${...}`` in a job's overrides or in multirun.yaml is shown as written: resolving it
    would put the environment (or a resolver's output) into the tables."""
    monkeypatch.setenv("SWEEP_SECRET", "hunter2")
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    multirun = {
        "hydra": {
            "sweeper": {"params": {"flow.A": "0.05,${oc.env:SWEEP_SECRET}"}},
            "overrides": {"task": ["train.total_frames=${oc.env:SWEEP_SECRET}"]},
        }
    }
    (sweep / "multirun.yaml").write_text(yaml.safe_dump(multirun))
    write_job(sweep, 0, ["flow.A=0.05", "train.total_frames=${oc.env:SWEEP_SECRET}"], metrics(0.1))
    write_job(sweep, 1, ["flow.A=${oc.env:SWEEP_SECRET}", "seed=${oc.env:SWEEP_SECRET}"])
    summarize(sweep, figures=False)
    for name in ("summary.csv", "summary_by_value.csv", "summary.md"):
        text = (sweep / name).read_text()
        assert "hunter2" not in text, name
        assert "${oc.env:SWEEP_SECRET}" in text, name
    rows = read_csv(sweep / "summary.csv")
    assert [(r["flow.A"], r["seed"]) for r in rows] == [
        ("0.05", ""),
        ("${oc.env:SWEEP_SECRET}", "${oc.env:SWEEP_SECRET}"),
    ]


def test_a_note_with_a_bar_keeps_the_markdown_table_whole(sweep_with_failures):
    (sweep_with_failures / "2" / "failed.json").write_text(
        json.dumps({"error": "a | b\nsecond line", "type": "ValueError"})
    )
    summarize(sweep_with_failures, figures=False)
    row = next(line for line in (sweep_with_failures / "summary.md").read_text().splitlines()
               if line.startswith("| 2 |"))  # fmt: skip
    assert "a \\| b" in row and "second line" not in row
    header = (sweep_with_failures / "summary.md").read_text().splitlines()[6]
    assert row.replace("\\|", "").count("|") == header.count("|")


def test_a_damaged_multirun_yaml_is_refused_in_one_line(sweep_with_failures, capsys):
    (sweep_with_failures / "multirun.yaml").write_text("hydra: [unclosed\n")
    with pytest.raises(SystemExit) as refused:
        main([str(sweep_with_failures), "--no-figures"])
    assert refused.value.code == 1
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and "multirun.yaml is damaged" in error[0]


def test_a_job_whose_run_cannot_be_read_back_is_left_out_of_the_figures(tmp_path, capsys):
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    write_job(sweep, 0, ["flow.A=0.05", "seed=0"], metrics(0.1))  # no .hydra/config.yaml
    write_job(sweep, 1, ["flow.A=0.12", "seed=0"], metrics(0.2))
    (sweep / "1" / "episodes.csv").write_text("frame,return,outcome,released_at_start\n1,x,y,1\n")
    written = summarize(sweep, figures=True)
    assert sweep / "summary.csv" in written and sweep / "Fig-sweep-energy-ratio.png" in written
    warnings = [line for line in capsys.readouterr().err.splitlines() if "warning: job" in line]
    assert any(w.startswith("warning: job 0: no trajectory panel") for w in warnings)
    assert any("job 1: no training curve" in w and "episodes.csv" in w for w in warnings)


def test_arrival_times_of_each_unit_are_compared_in_free_fall_times(tmp_path):
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    units = {"lattice_mach_0100": ("lattice", 0.1, 70.0), "free_fall": ("free_fall", 0.1, 4.0)}
    for job, (name, (unit, mach, arrival)) in enumerate(units.items()):
        flow = {"name": "rayleigh_benard", "units": unit, "lattice_mach": mach}
        result = {**metrics(0.3), "arrival_time_median": arrival, "flow": flow}
        write_job(sweep, job, [f"+rb_unit={name}", "seed=0"], result)
    written = summarize(sweep, figures=True)
    assert sweep / "Fig-sweep-by-value.png" in written
    rows = read_csv(sweep / "summary.csv")
    free_fall = [float(r["arrival_time_median_free_fall"]) for r in rows]
    assert free_fall == pytest.approx([70.0 * 0.1 / 3**0.5, 4.0])
    assert [float(r["time_unit_free_fall"]) for r in rows] == pytest.approx([0.1 / 3**0.5, 1.0])
    # the panel is in free-fall times where every flow converts, whether or not a job arrived
    converts = {"status": "ok", "time_unit_free_fall": 1.0, "arrival_time_median_free_fall": None}
    assert by_value_panels([converts])[1][0] == "arrival_time_median_free_fall"
    other = {"status": "ok", "time_unit_free_fall": None, "arrival_time_median_free_fall": None}
    assert by_value_panels([converts, other])[1][0] == "arrival_time_median"
    groups = {g["rb_unit"]: g for g in read_csv(sweep / "summary_by_value.csv")}
    assert float(groups["free_fall"]["arrival_time_free_fall_iqm"]) == pytest.approx(4.0)
