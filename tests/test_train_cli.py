"""The training entry point end to end: files it writes, evaluation, sweeps, bad configs."""

import csv
import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from migration.checkpoint import load_checkpoint, verify_file
from migration.logs import PHASES, read_evaluations
from tests.conftest import ROOT, TINY_TRAIN, evaluation_columns, run_in_process

METRIC_KEYS = {
    "flow",
    "episodes",
    "success_rate",
    "arrival_time",
    "E_propel_smart",
    "E_propel_naive",
    "energy_ratio",
    "E_total_smart",
    "E_total_naive",
    "angle_correlation",
    "return",
}
FIGURES = [
    "Fig-DG_trajectory.png",
    "Fig-DG-trajectory-compare.png",
    "Fig-DG-energy-compare.png",
    "Fig-DG-training.png",
    "Fig-DG_trajectory_with_prop_velocity.png",
]


def test_training_writes_checkpoints_logs_and_evaluation(tiny_run):
    for name in ("last.pt", "best.pt"):
        data = torch.load(tiny_run / "checkpoints" / name, weights_only=True)
        assert data["format"].startswith("migration-checkpoint")
        assert any(k.endswith("weight") for k in data["actor"])
    last = torch.load(tiny_run / "checkpoints" / "last.pt", weights_only=True)
    assert last["progress"]["frames"] >= 3072 and last["progress"]["updates"] > 0

    with open(tiny_run / "episodes.csv", newline="") as file:
        rows = list(csv.DictReader(file))
    assert rows, "no finished episode was logged"
    assert set(rows[0]) >= {"frame", "return", "outcome", "arrival_time", "E_propel"}
    frames = [int(r["frame"]) for r in rows]
    assert frames == sorted(frames) and frames[-1] <= last["progress"]["frames"]
    assert {r["outcome"] for r in rows} <= {"arrived", "left", "timeout"}
    for r in rows:
        assert (r["arrival_time"] != "") == (r["outcome"] == "arrived")

    assert list(tiny_run.glob("tensorboard/**/events.out.tfevents.*"))
    assert (tiny_run / ".hydra" / "config.yaml").is_file()

    metrics = json.loads((tiny_run / "eval" / "metrics.json").read_text())
    assert set(metrics) >= METRIC_KEYS
    assert metrics["flow"]["name"] == "double_gyre"
    assert 0.0 <= metrics["success_rate"] <= 1.0
    if metrics["success_rate"] == 0:  # no arrival: no naive twin to compare energies with
        assert metrics["energy_ratio"] is None and metrics["E_propel_naive"] is None
    for figure in FIGURES:
        path = tiny_run / "eval" / figure
        assert path.stat().st_size > 10_000, figure  # a drawn PNG, not an empty file


def test_the_phases_of_each_evaluation_row_add_up_to_the_loops_wall_clock(tiny_run):
    rows = read_evaluations(tiny_run / "evaluations.csv")
    assert rows
    for row in rows:
        spent = [row[f"{phase}_s"] for phase in PHASES]
        assert all(seconds >= 0 for seconds in spent) and row["update_s"] > 0
        assert sum(spent) == pytest.approx(row["wall_time"], rel=1e-9, abs=1e-9)
    assert [r["wall_time"] for r in rows] == sorted(r["wall_time"] for r in rows)


OUTCOME = ("frames", "updates", "wall_time", "return", "success_rate", "energy_ratio")


def evaluations_of(run_dir: Path) -> list[list[dict[str, str]]]:
    """The rows of each evaluation of a run (those written together share their ``wall_time``),
    the policy now last, without their ``wall_time``."""
    groups: dict[str, list[dict[str, str]]] = {}
    for row in evaluation_columns(run_dir, *OUTCOME, "angle_correlation"):
        groups.setdefault(row.pop("wall_time"), []).append(row)
    return list(groups.values())


def tiny_run_with(run_dir: Path, override: str) -> Path:
    """The tiny run's training with one override more, into ``run_dir``, without figures (its
    rows and networks are compared with the tiny run's, not its figures)."""
    result = run_in_process(
        "migration.train", *TINY_TRAIN, override, "eval.figures=false", f"hydra.run.dir={run_dir}"
    )
    assert result.returncode == 0, result.stderr[-3000:]
    return run_dir


def test_evaluating_after_every_batch_leaves_the_training_as_it_is(tiny_run, tmp_path):
    """An evaluation draws none of the training's random numbers: a run evaluated after every
    batch (256 frames) has every row of the tiny run evaluated every 1024 frames (its policies
    now and the snapshots between), and ends with the same networks."""
    run_dir = tiny_run_with(tmp_path / "dense", "train.eval_every_frames=256")
    dense, sparse = evaluations_of(run_dir), evaluations_of(tiny_run)
    assert len(dense) == 12 and len(sparse) == 3
    assert [group[-1]["frames"] for group in sparse] == ["1024", "2048", "3072"]
    dense_rows = {row["updates"]: row for group in dense for row in group}
    sparse_rows = [row for group in sparse for row in group]
    assert len(sparse_rows) > len(sparse)  # snapshots among them
    assert all(dense_rows[row["updates"]] == row for row in sparse_rows)
    ours, theirs = (load_checkpoint(run / "checkpoints" / "last.pt") for run in (run_dir, tiny_run))
    for key in ("actor", "loss"):
        assert ours[key].keys() == theirs[key].keys()
        assert all(torch.equal(ours[key][k], theirs[key][k]) for k in ours[key]), key


def test_snapshots_since_the_last_evaluation_are_evaluated_and_change_nothing_else(
    tiny_run, tmp_path
):
    """With ``train.eval_snapshot_every=4`` each evaluation has a row for the policy after every
    multiple of 4 updates since the evaluation before, with the frames collected then, and last
    the row of the policy now, which is the tiny run's (every 8) row to the digit, as are the
    snapshots both have; the networks end as the tiny run's; best.pt is the best row, and the
    final evaluation of it gives that row's metrics again."""
    run_dir = tiny_run_with(tmp_path / "snapshots", "train.eval_snapshot_every=4")
    groups, theirs = evaluations_of(run_dir), evaluations_of(tiny_run)
    assert [g[-1] for g in groups] == [g[-1] for g in theirs]  # the policies now
    assert [g[-1]["frames"] for g in groups] == ["1024", "2048", "3072"]
    before = 0  # updates at the evaluation before
    for rows in groups:
        *snapshots, now = rows
        updates = int(now["updates"])
        assert [int(r["updates"]) for r in snapshots] == [
            u for u in range(4, updates, 4) if u > before
        ]
        frames = [int(r["frames"]) for r in rows]
        assert frames == sorted(frames) and frames[0] > int(now["frames"]) - 1024
        assert len({r["return"] for r in rows}) == len(rows)  # as many policies as rows
        before = updates
    every_8 = {row["updates"]: row for group in theirs for row in group}
    ours = [row for group in groups for row in group]
    assert sum(row["updates"] in every_8 for row in ours) > len(groups)
    assert all(every_8[row["updates"]] == row for row in ours if row["updates"] in every_8)
    last, tiny = (load_checkpoint(run / "checkpoints" / "last.pt") for run in (run_dir, tiny_run))
    for key in ("actor", "loss"):
        assert all(torch.equal(last[key][k], tiny[key][k]) for k in last[key]), key
    best = max(ours, key=lambda row: float(row["return"]))
    saved = load_checkpoint(run_dir / "checkpoints" / "best.pt")["metrics"]
    assert (str(saved["frames"]), str(saved["updates"])) == (best["frames"], best["updates"])
    final = json.loads((run_dir / "eval" / "metrics.json").read_text())
    assert final["checkpoint"] == "best.pt" and final["validation"]["return"] == saved["return"]
    assert final["set"] == "test" and final["selection"]["policies_screened"] == len(ours)
    assert best not in [group[-1] for group in groups]  # a snapshot, not a policy now


def test_tensorboard_has_the_promised_scalars(tiny_run):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    (events,) = tiny_run.glob("tensorboard/**/events.out.tfevents.*")
    acc = EventAccumulator(str(events))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    for tag in (
        "episode/return",
        "episode/success",
        "episode/E_propel",
        "train/loss_qvalue",
        "train/loss_actor",
        "train/alpha",
        "eval/return",
    ):
        assert tag in tags, tag


def test_evaluate_command_reproduces_the_final_metrics(tiny_run):
    before = json.loads((tiny_run / "eval" / "metrics.json").read_text())
    result = run_in_process("migration.evaluate", str(tiny_run))
    assert result.returncode == 0, result.stderr[-2000:]
    after = json.loads((tiny_run / "eval" / "metrics.json").read_text())
    assert after == before  # deterministic policy, deterministic flow


def test_evaluate_refuses_a_folder_that_is_no_run(tmp_path):
    result = run_in_process("migration.evaluate", str(tmp_path))
    assert result.returncode != 0
    assert "not a training run folder" in result.stderr


def test_multirun_sweeps_the_flow_amplitude(tmp_path):
    sweep = tmp_path / "sweep"
    result = run_in_process(
        "migration.train",
        "-m",
        "flow.A=0.08,0.12",
        *TINY_TRAIN,
        "train.total_frames=1024",
        "eval.figures=false",
        f"hydra.sweep.dir={sweep}",
    )
    assert result.returncode == 0, result.stderr[-3000:]
    amplitudes = sorted(
        json.loads(p.read_text())["flow"]["A"] for p in sweep.glob("*/eval/metrics.json")
    )
    assert amplitudes == [0.08, 0.12]


# Refused before any work starts, through the real entry point. Every range check is tested at
# its boundary on the dataclasses in tests/test_schema.py; here only what the entry point adds:
# values Hydra or OmegaConf refuse while composing, the resume folder, and one range check
# to show that validation runs and is reported in one line. On the tiny budget and a short
# timeout, so that a missing check fails in seconds, not after a full training.
BAD_CONFIGS = [
    ("flow.A=abc", "flow.A"),  # the wrong type
    ("flow=no_such_flow", "flow"),  # no such option
    ("agent=no_such_agent", "agent"),
    ("resume=/nonexistent/run", "resume"),
    ("env.time_bonus=-1", "env.time_bonus"),  # a range check of migration.schema.validate
]


@pytest.mark.parametrize("override, field", BAD_CONFIGS, ids=[o for o, _ in BAD_CONFIGS])
def test_bad_config_fails_fast_naming_the_field(override, field, tmp_path):
    run = tmp_path / "run"
    result = run_in_process(
        "migration.train", *TINY_TRAIN, override, f"hydra.run.dir={run}", timeout=60
    )
    assert result.returncode != 0
    message = result.stderr + result.stdout
    assert field in message, message[-2000:]
    assert "Traceback" not in message
    assert not (run / "checkpoints").exists()


def test_stop_when_solved_keeps_and_evaluates_the_first_policy_that_meets_the_bar(carried_run):
    run_dir = carried_run
    solved = torch.load(run_dir / "checkpoints" / "solved.pt", weights_only=True)
    first = evaluations_of(run_dir)[0][0]  # of the first evaluation, its first policy
    assert solved["metrics"]["solved"] and first["updates"] == str(solved["metrics"]["updates"])
    last = torch.load(run_dir / "checkpoints" / "last.pt", weights_only=True)
    assert last["progress"]["first_solved"] == solved["metrics"]["frames"] == int(first["frames"])
    assert last["progress"]["frames"] == 1024  # stopped at that first evaluation
    metrics = json.loads((run_dir / "eval" / "metrics.json").read_text())
    assert metrics["checkpoint"] == "solved.pt" and metrics["validation"]["success_rate"] == 1.0
    assert metrics["selection"]["policies_screened"] == 1  # the first policy evaluated
    # the test set: every start is carried to the goal
    assert metrics["set"] == "test" and metrics["success_rate"] == 1.0
    start = metrics["paper_start"]
    assert start["E_propel_naive"] > 0 and start["energy_ratio"] == pytest.approx(
        start["E_propel_smart"] / start["E_propel_naive"]
    )
    assert start["energy_ratio_median"] == start["energy_ratio"]


# ------------------------------------------------------------------- one folder, one writer
def test_a_second_writer_is_refused_at_once_naming_the_first(tmp_path):
    """Two real processes: while a training holds its folder, a resume of it and an
    evaluation into it, from the test's process, are refused in one line naming the
    training's process id."""
    run_dir = tmp_path / "run"
    first = subprocess.Popen(
        [sys.executable, "-m", "migration.train", *TINY_TRAIN, "train.total_frames=100000",
         "eval.figures=false", f"hydra.run.dir={run_dir}"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while not (run_dir / "checkpoints" / "last.pt").is_file():
            assert first.poll() is None, first.communicate()[1][-2000:]
            assert time.monotonic() < deadline, "no checkpoint appeared"
            time.sleep(0.05)
        assert (run_dir / ".writer.pid").read_text().strip() == str(first.pid)
        second = run_in_process("migration.train", f"resume={run_dir}", timeout=60)
        evaluation = run_in_process("migration.evaluate", str(run_dir), timeout=60)
        assert first.poll() is None, "the first training ended before the second writer came"
    finally:
        first.send_signal(signal.SIGINT)
        _, err = first.communicate(timeout=120)
    assert first.returncode == 0, err[-2000:]  # the first one stopped as asked, unharmed
    busy = f"{run_dir} is in use by process {first.pid}"
    for result, status in ((second, 2), (evaluation, 1)):
        assert result.returncode == status, result.stderr[-2000:]
        errors = [line for line in result.stderr.splitlines() if line.startswith("error:")]
        assert len(errors) == 1 and busy in errors[0], result.stderr[-2000:]
    assert not (run_dir / "eval").exists() and not (run_dir / ".writer.pid").exists()
    last = load_checkpoint(run_dir / "checkpoints" / "last.pt")  # whole, and its buffer too
    for name, record in last["buffer"]["files"].items():
        verify_file(run_dir / "checkpoints" / last["buffer"]["dir"] / name, record)


def test_a_resume_into_another_output_folder_is_refused(tiny_run, tmp_path):
    elsewhere = tmp_path / "elsewhere"
    result = run_in_process(
        "migration.train", f"resume={tiny_run}", f"hydra.run.dir={elsewhere}", timeout=60
    )
    assert result.returncode == 2
    assert result.stderr.strip().splitlines()[-1] == (
        f"error: resume={str(tiny_run)!r} is not allowed: the output folder, not {elsewhere}: "
        "a resumed run writes into its own folder"
    )
    assert not elsewhere.exists()


def test_a_fresh_run_into_a_folder_holding_a_run_is_refused(tiny_run, tmp_path):
    run_dir = tmp_path / "copy"
    shutil.copytree(tiny_run, run_dir)
    last = (run_dir / "checkpoints" / "last.pt").read_bytes()
    config = (run_dir / ".hydra" / "config.yaml").read_text()
    result = run_in_process(
        "migration.train", *TINY_TRAIN, "seed=3", f"hydra.run.dir={run_dir}", timeout=60
    )
    assert result.returncode == 2
    assert "hydra.run.dir=" in result.stderr and "holding no training run" in result.stderr
    assert (run_dir / "checkpoints" / "last.pt").read_bytes() == last
    # Hydra wrote this start's config over the run's before any check ran; it is put back
    assert (run_dir / ".hydra" / "config.yaml").read_text() == config


def test_a_failed_job_of_a_sweep_is_recorded_and_the_sweep_goes_on(tmp_path):
    sweep = tmp_path / "sweep"
    result = run_in_process(
        "migration.train",
        "-m",
        "seed=-1,0",
        *TINY_TRAIN,
        "train.total_frames=1024",
        "eval.figures=false",
        f"hydra.sweep.dir={sweep}",
    )
    assert result.returncode == 0, result.stderr[-3000:]
    failed = json.loads((sweep / "0" / "failed.json").read_text())
    assert failed["type"] == "ConfigError" and failed["error"].startswith("seed=-1")
    assert (sweep / "1" / "eval" / "metrics.json").is_file()
    assert not (sweep / "1" / "failed.json").exists()
