"""Training in the recorded Rayleigh-Benard flow through the real entry point, on a tiny
recording made on first use."""

import json

import pytest

from tests.conftest import TINY_TRAIN, run_in_process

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
TINY_TASK = ["env.dt=0.1", "env.propel_max=0.2", "env.release_time_span=10", "eval.episodes=4"]


@pytest.fixture(scope="module")
def rb_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("rb")
    run_dir = root / "run"
    result = run_in_process(
        "migration.train",
        *TINY_TRAIN,
        *TINY_RECORDING,
        *TINY_TASK,
        f"flow.cache_dir={root / 'recordings'}",
        f"hydra.run.dir={run_dir}",
    )
    assert result.returncode == 0, result.stderr[-3000:]
    return run_dir


def test_training_evaluates_over_held_out_release_times_and_draws_the_rb_figures(rb_run):
    metrics = json.loads((rb_run / "eval" / "metrics.json").read_text())
    assert metrics["flow"]["name"] == "rayleigh_benard" and metrics["episodes"] == 4
    assert len(metrics["outcomes"]) == 4 and 0.0 <= metrics["success_rate"] <= 1.0
    # four releases spread over [release_time_span, duration - t_max] = [10, 17]
    assert metrics["release_times"] == pytest.approx([10.0, 12 + 1 / 3, 14 + 2 / 3, 17.0])
    for key in ("energy_ratio_median", "energy_ratio_quartiles", "angle_correlation_circular"):
        assert key in metrics
    for name in ("Fig-RB_trajectory", "Fig-RB_trajectory-compare", "Fig-RB-energy-compare"):
        assert (rb_run / "eval" / f"{name}.png").stat().st_size > 10_000, name
    assert (rb_run / "eval" / "Fig-RB-training.png").is_file()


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
