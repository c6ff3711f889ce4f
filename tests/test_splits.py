"""The training, validation and test sets (migration/splits.py): disjoint, judged and read as
documented in docs/evaluation.md."""

import json

import pytest
import torch
from omegaconf import OmegaConf

from migration import splits
from migration.agents.sac import SACConfig
from migration.flows.double_gyre import DoubleGyreConfig
from migration.flows.rayleigh_benard import RecordedRayleighBenardConfig
from migration.metrics import is_solved
from migration.schema import SolvedConfig, TrainConfig, typed_config, validate
from tests.conftest import TINY_TRAIN, reads_logged, run_in_process

DOMAIN = (2.0, 1.0)


def double_gyre() -> TrainConfig:
    return TrainConfig(flow=DoubleGyreConfig(), agent=SACConfig())


def rayleigh_benard() -> TrainConfig:
    """The paper's Rayleigh-Benard task (the case's defaults), its recording never built."""
    cfg = TrainConfig(flow=RecordedRayleighBenardConfig(), agent=SACConfig())
    cfg.env.t_max, cfg.env.release_time_span = 150.0, 2500.0
    cfg.eval.validation_episodes, cfg.eval.test_episodes, cfg.eval.test_flow_seed = 32, 20, 1
    return cfg


def test_double_gyre_sets_start_at_the_paper_start_and_then_apart_in_the_corner_square():
    cfg = double_gyre()
    validate(cfg)
    validation = splits.validation_set(cfg, DOMAIN)
    test, phases = splits.test_sets(cfg, DOMAIN, period=10.0)
    assert len(validation) == 32 and len(test) == 101 and len(phases) == 32
    for episodes in (validation, test):
        assert episodes.starts[0].tolist() == [2.0, 1.0]  # the paper's start, at flow time 0
        assert (episodes.release_times == 0).all()
        drawn = episodes.starts[1:]
        assert ((drawn >= torch.tensor([1.95, 0.95])) & (drawn < torch.tensor([2.0, 1.0]))).all()
    shared = (validation.starts[1:, None] == test.starts[None, 1:]).all(-1)  # [31, 100]
    assert not shared.any()
    assert len({tuple(p) for p in test.starts.tolist()}) == 101  # no start counted twice
    # the phases: the paper's start at 32 flow times over one period
    assert phases.starts is None
    assert phases.release_times.tolist() == pytest.approx([10.0 * k / 32 for k in range(32)])
    # the same sets for every training seed
    cfg.seed = 7
    assert torch.equal(splits.validation_set(cfg, DOMAIN).starts, validation.starts)


def test_the_recorded_flow_sets_are_disjoint_in_flow_time_and_realisation():
    cfg = rayleigh_benard()
    validate(cfg)
    duration, t_max, span = cfg.flow.time_span, cfg.env.t_max, cfg.env.release_time_span
    validation = splits.validation_set(cfg, DOMAIN).release_times
    # training releases before span read flow time up to span + t_max; validation reads after
    assert validation.min() >= span + t_max and validation.max() + t_max <= duration
    (test,) = splits.test_sets(cfg, DOMAIN, period=None)
    gaps = test.release_times.diff()
    assert len(test) == 20 and gaps.min() >= t_max and test.release_times.max() + t_max <= duration
    assert splits.independent_releases(test.release_times, t_max) == 20
    assert splits.independent_releases(validation, t_max) < 32  # overlapping: for choosing only
    tested = splits.test_flow_config(cfg)
    assert tested.seed == 1 != cfg.flow.seed and tested.recording_path is None
    assert splits.test_flow_config(double_gyre()) is not None


@pytest.mark.parametrize(
    ("change", "key"),
    [
        ({"test_seed": 1}, "eval.test_seed"),  # the validation seed: the same starts
        ({"start_square": 0.0}, "eval.validation_episodes"),  # 32 copies of one episode
        ({"test_flow_seed": 3}, "eval.test_flow_seed"),  # the double gyre has no realisations
    ],
)
def test_overlapping_double_gyre_sets_are_refused(change, key):
    cfg = double_gyre()
    for name, value in change.items():
        setattr(cfg.eval, name, value)
    with pytest.raises(ValueError, match=key):
        validate(cfg)


@pytest.mark.parametrize(
    ("change", "key"),
    [
        ({"env.release_time_span": 3200.0}, "env.release_time_span"),  # no validation block
        ({"eval.test_episodes": 24}, "eval.test_episodes"),  # closer than t_max
        ({"eval.test_flow_seed": 0}, "eval.test_flow_seed"),  # the training's realisation
        ({"eval.test_flow_seed": None}, "eval.test_flow_seed"),
    ],
)
def test_overlapping_recorded_flow_sets_are_refused(change, key):
    cfg = rayleigh_benard()
    for name, value in change.items():
        group, field = name.split(".")
        setattr(getattr(cfg, group), field, value)
    with pytest.raises(ValueError, match=key):
        validate(cfg)


def test_solved_is_judged_on_the_medians_of_the_validation_episodes():
    bar = SolvedConfig(min_success_rate=0.9)
    metrics = {
        "success_rate": 0.95,
        "energy_ratio_median": 0.19,
        "arrival_time_median": 12.5,
        "angle_correlation_median": 0.55,
        # the means miss the bar: a few poor episodes do not decide it
        "energy_ratio": 0.3,
        "arrival_time": 14.0,
        "angle_correlation": 0.2,
    }
    assert is_solved(metrics, bar)
    for key, value in (
        ("energy_ratio_median", 0.21),
        ("arrival_time_median", 13.5),
        ("angle_correlation_median", 0.45),
        ("success_rate", 0.85),
    ):
        assert not is_solved({**metrics, key: value}, bar), key


def test_no_test_episode_is_read_before_the_final_evaluation(tmp_path):
    run_dir = tmp_path / "run"
    with pytest.MonkeyPatch.context() as patch, reads_logged(patch) as log:
        result = run_in_process(
            "migration.train", *TINY_TRAIN, "eval.figures=false", f"hydra.run.dir={run_dir}"
        )
    assert result.returncode == 0, result.stderr[-3000:]
    cfg = double_gyre()
    validation = splits.validation_set(cfg, DOMAIN).starts[1:]  # [31, 2], the paper's aside
    test = splits.test_sets(cfg, DOMAIN, period=10.0)[0].starts[1:]  # [100, 2]

    def read(points: torch.Tensor, phase: str) -> torch.Tensor:
        """Which of ``points`` [P, 2] some read of ``phase`` asked for, exactly."""
        found = torch.zeros(len(points), dtype=torch.bool)
        for _, reads in log:
            for when, positions, _ in reads:
                if when == phase:
                    found |= (points[:, None] == positions[None]).all(-1).any(-1)
        return found

    assert read(validation, "training").all()  # the detector sees the periodic evaluations
    assert not read(test, "training").any()
    assert read(test, "final").all()
    metrics = json.loads((run_dir / "eval" / "metrics.json").read_text())
    assert metrics["set"] == "test" and metrics["episodes"] == 101
    assert metrics["starts"] == test.new_tensor(metrics["starts"]).tolist()
    assert metrics["starts"][1:] == test.tolist() and metrics["validation"]["episodes"] == 32
    assert {"policies_screened", "neighbours_evaluated", "neighbours_meeting_bar"} <= set(
        metrics["selection"]
    )
    assert metrics["paper_start"]["episodes"] == 1 and metrics["test_phases"]["episodes"] == 32


def test_a_rayleigh_benard_run_from_before_the_sets_gets_its_flows_test_set():
    stored = {"flow": {"name": "rayleigh_benard"}, "agent": {"name": "sac"}}
    stored["eval"] = {"episodes": 32}  # the one evaluation count of a run from before
    cfg = typed_config(OmegaConf.create(stored))
    assert cfg.eval.validation_episodes == 32
    assert (cfg.eval.test_episodes, cfg.eval.test_flow_seed) == (20, 1)  # the case's
