"""Training in the recorded Rayleigh-Benard flow through the real entry point, on a tiny
recording (the suite's ``tiny_recordings``)."""

import csv
import json

import pytest

from migration.logs import read_failures
from migration.run_folder import RunFolder
from tests.conftest import TINY_TRAIN, reads_logged, run_in_process

# A coarse Ra = 1e5 cell, recorded for 20 free-fall times after 5 of spin-up: seconds to make.
TINY_RECORDING = [
    "flow=rayleigh_benard",
    "flow.ra=1e5",
    "flow.resolution=16",
    "flow.allow_coarse=true",
    "flow.compile=false",
    "flow.spinup=5",
    "flow.interval=0.1",
    "flow.recording_duration=20",
    "flow.stored_resolution=16",
    "flow.units=free_fall",
]
TINY_TASK = [
    "env.dt=0.1",
    "env.propel_max=0.2",
    "env.release_time_span=10",
    "eval.validation_episodes=4",
    "eval.test_episodes=4",
]


@pytest.fixture(scope="module")
def rb_run(tmp_path_factory, tiny_recordings):
    """A tiny training, every flow it builds logging its reads (:func:`reads_logged`)."""
    root = tmp_path_factory.mktemp("rb")
    run_dir = root / "run"
    with pytest.MonkeyPatch.context() as patch, reads_logged(patch) as log:
        result = run_in_process(
            "migration.train",
            *TINY_TRAIN,
            *TINY_RECORDING,
            *TINY_TASK,
            f"flow.cache_dir={tiny_recordings}",
            f"hydra.run.dir={run_dir}",
        )
    assert result.returncode == 0, result.stderr[-3000:]
    return run_dir, log


def test_training_validates_after_its_span_and_tests_on_a_second_recording(rb_run):
    run_dir, log = rb_run
    metrics = json.loads((run_dir / "eval" / "metrics.json").read_text())
    assert metrics["flow"]["name"] == "rayleigh_benard" and metrics["episodes"] == 4
    assert len(metrics["outcomes"]) == 4 and 0.0 <= metrics["success_rate"] <= 1.0
    # validation: four releases over [release_time_span + t_max, duration - t_max] = [13, 17]
    assert metrics["validation"]["release_times"] == pytest.approx(
        [13.0, 14 + 1 / 3, 15 + 2 / 3, 17.0]
    )
    # test: four releases t_max = 3 or more apart over [0, 17] of the recording of seed 1
    assert metrics["release_times"] == pytest.approx([0.0, 17 / 3, 34 / 3, 17.0])
    assert metrics["independent_releases"] == 4 and metrics["test_flow_seed"] == 1
    # the training recording (seed 0) is read in training, the test recording (seed 1) only
    # by the final evaluation, and training reads no flow time of the validation block
    by_seed = {}
    for flow_cfg, reads in log:
        by_seed.setdefault(flow_cfg.seed, []).extend(reads)
    assert {phase for phase, _, _ in by_seed[1]} == {"final"}
    assert any(phase == "training" for phase, _, _ in by_seed[0])
    for key in ("energy_ratio_median", "energy_ratio_quartiles", "angle_correlation_circular"):
        assert key in metrics
    for name in ("Fig-RB_trajectory", "Fig-RB_trajectory-compare", "Fig-RB-energy-compare"):
        assert (run_dir / "eval" / f"{name}.png").stat().st_size > 10_000, name
    assert (run_dir / "eval" / "Fig-RB-training.png").is_file()


def test_the_first_failed_validation_releases_are_kept_for_the_training_figure(rb_run):
    run_dir, _ = rb_run
    with open(run_dir / "evaluations.csv") as file:
        rates = [float(row["success_rate"]) for row in csv.DictReader(file)]
    failures = read_failures(RunFolder(run_dir).failures_pt)
    assert len(failures) == (min(2, sum(round(4 * (1 - r)) for r in rates)))
    for failure in failures:
        assert failure["outcome"] in ("left", "timeout")
        assert failure["position"].shape[1] == 2 and failure["frames"] > 0


def test_observing_temperature_in_a_flow_without_one_is_refused(tmp_path):
    result = run_in_process(
        "migration.train", "env.observe_temperature=true", f"hydra.run.dir={tmp_path}", timeout=60
    )
    assert result.returncode == 2
    assert "env.observe_temperature" in result.stderr and "Traceback" not in result.stderr


def test_release_times_beyond_the_recording_are_refused(tmp_path):
    result = run_in_process(
        "migration.train",
        *TINY_RECORDING,
        "env.release_time_span=100",
        f"hydra.run.dir={tmp_path / 'run'}",
        timeout=60,
    )
    assert result.returncode == 2
    assert "env.release_time_span" in result.stderr, result.stderr[-2000:]
    assert not (tmp_path / "run").exists()


def test_the_trajectory_figure_is_drawn_at_the_papers_times_scaled_to_the_arrival():
    from migration.cases.rayleigh_benard_case import PAPER_TIMES
    from migration.plots import snapshot_times

    assert snapshot_times(65.0, PAPER_TIMES) == pytest.approx([15.0, 30.0, 45.0, 65.0])
    assert snapshot_times(78.0, PAPER_TIMES) == pytest.approx([18.0, 36.0, 54.0, 78.0])
    assert snapshot_times(8.2) == pytest.approx([2.2, 4.2, 6.7, 8.2])  # the double gyre's
