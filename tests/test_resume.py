"""Interrupted runs resume exactly; killed runs leave nothing truncated; pickles are refused."""

import csv
import json
import os
import pickle
import signal
import subprocess
import sys
import time

import pytest
import torch

from tests.conftest import ROOT, TINY_TRAIN, evaluation_columns, run_in_process

# Longer than the shared tiny run so that a signal lands part way; checkpoints every batch.
RUN = [
    *TINY_TRAIN,
    "train.total_frames=6144",
    "train.checkpoint_every_frames=2048",
    "eval.figures=false",
]


def start(run_dir) -> subprocess.Popen:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen(
        [sys.executable, "-m", "migration.train", *RUN, f"hydra.run.dir={run_dir}"],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def wait_for_checkpoint(run_dir, process, timeout=300.0) -> None:
    last = run_dir / "checkpoints" / "last.pt"
    deadline = time.monotonic() + timeout
    while not last.exists():
        assert process.poll() is None, process.communicate()[1][-2000:]
        assert time.monotonic() < deadline, "no checkpoint appeared"
        time.sleep(0.05)


def finished(run_dir):
    last = torch.load(run_dir / "checkpoints" / "last.pt", weights_only=True)
    buffer_size = last["buffer"]["size"]
    with open(run_dir / "episodes.csv", newline="") as file:
        rows = list(csv.reader(file))
    metrics = json.loads((run_dir / "eval" / "metrics.json").read_text())
    return last["progress"], buffer_size, rows, metrics


def evaluated_policies(run_dir) -> list[dict[str, str]]:
    """Each row of ``evaluations.csv`` without its clock columns: which policy (frames, updates)
    and how it did, in the order written."""
    return evaluation_columns(
        run_dir, "frames", "updates", "return", "success_rate", "energy_ratio", "solved"
    )


@pytest.fixture(scope="module")
def reference_dir(tmp_path_factory):
    """The folder of an uninterrupted run of RUN."""
    run_dir = tmp_path_factory.mktemp("whole") / "run"
    result = run_in_process("migration.train", *RUN, f"hydra.run.dir={run_dir}")
    assert result.returncode == 0, result.stderr[-2000:]
    return run_dir


@pytest.fixture(scope="module")
def reference(reference_dir):
    """What an uninterrupted run of RUN ends with."""
    return finished(reference_dir)


def test_sigint_then_resume_equals_an_uninterrupted_run(tmp_path, reference, reference_dir):
    run_dir = tmp_path / "run"
    process = start(run_dir)
    wait_for_checkpoint(run_dir, process)
    process.send_signal(signal.SIGINT)
    _, err = process.communicate(timeout=300)
    assert process.returncode == 0, err[-2000:]
    assert "resume with: python -m migration.train resume=" in err
    stopped = torch.load(run_dir / "checkpoints" / "last.pt", weights_only=True)["progress"]
    assert stopped["frames"] < 6144, "the signal came too late to interrupt anything"
    assert not (run_dir / "eval" / "metrics.json").exists()

    result = run_in_process("migration.train", f"resume={run_dir}")
    assert result.returncode == 0, result.stderr[-2000:]
    progress, buffer_size, rows, metrics = finished(run_dir)
    ref_progress, ref_buffer_size, ref_rows, ref_metrics = reference
    assert progress["frames"] == ref_progress["frames"] == 6144
    assert progress["updates"] == ref_progress["updates"]
    assert buffer_size == ref_buffer_size == 6144
    assert rows == ref_rows  # same episodes, same returns, no duplicate and no gap
    assert metrics == ref_metrics
    # the snapshots taken before the signal were evaluated before its checkpoint, the rest after
    assert evaluated_policies(run_dir) == evaluated_policies(reference_dir)


def test_sigkill_leaves_loadable_files_and_resume_finishes(tmp_path, reference, reference_dir):
    run_dir = tmp_path / "run"
    process = start(run_dir)
    wait_for_checkpoint(run_dir, process)
    time.sleep(1.0)
    process.kill()
    process.communicate(timeout=60)

    last = torch.load(run_dir / "checkpoints" / "last.pt", weights_only=True)
    assert last["progress"]["frames"] > 0
    for name in ("episodes.csv", "evaluations.csv"):
        with open(run_dir / name, newline="") as file:
            rows = list(csv.reader(file))
        assert rows and all(len(r) == len(rows[0]) for r in rows), name
    assert not list(run_dir.rglob("*.tmp")), "a temporary file was left as if it were real"

    result = run_in_process("migration.train", f"resume={run_dir}")
    assert result.returncode == 0, result.stderr[-2000:]
    progress, buffer_size, rows, metrics = finished(run_dir)
    ref_progress, ref_buffer_size, ref_rows, ref_metrics = reference
    assert progress["frames"] == ref_progress["frames"]
    assert buffer_size == ref_buffer_size
    assert rows == ref_rows
    assert metrics == ref_metrics
    assert evaluated_policies(run_dir) == evaluated_policies(reference_dir)


def test_same_seed_gives_identical_runs(tmp_path, reference):
    run_dir = tmp_path / "again"
    result = run_in_process("migration.train", *RUN, f"hydra.run.dir={run_dir}")
    assert result.returncode == 0, result.stderr[-2000:]
    _, _, rows, metrics = finished(run_dir)
    _, _, ref_rows, ref_metrics = reference
    assert rows == ref_rows and metrics == ref_metrics


class Payload:
    """Unpickling this runs a shell command that leaves a marker file behind."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_a_crafted_pickle_checkpoint_is_refused_and_runs_nothing(tiny_run, tmp_path):
    marker = tmp_path / "pwned"
    fake = tmp_path / "fake_run"
    (fake / "checkpoints").mkdir(parents=True)
    (fake / ".hydra").mkdir()
    (fake / ".hydra" / "config.yaml").write_text((tiny_run / ".hydra" / "config.yaml").read_text())
    for name in ("best.pt", "last.pt"):
        with open(fake / "checkpoints" / name, "wb") as file:
            pickle.dump({"format": "migration-checkpoint-v1", "x": Payload(marker)}, file)

    evaluated = run_in_process("migration.evaluate", str(fake))
    resumed = run_in_process("migration.train", f"resume={fake}")
    for result in (evaluated, resumed):
        assert result.returncode != 0
        assert "is not a migration checkpoint" in result.stderr, result.stderr[-2000:]
    assert not marker.exists(), "unpickling the checkpoint executed code"


def test_a_file_that_is_not_a_checkpoint_is_refused(tiny_run, tmp_path):
    fake = tmp_path / "fake_run"
    (fake / "checkpoints").mkdir(parents=True)
    (fake / ".hydra").mkdir()
    (fake / ".hydra" / "config.yaml").write_text((tiny_run / ".hydra" / "config.yaml").read_text())
    (fake / "checkpoints" / "best.pt").write_bytes(b"not a checkpoint at all")
    torch.save({"weights": torch.zeros(3)}, fake / "checkpoints" / "last.pt")
    for result in (
        run_in_process("migration.evaluate", str(fake)),
        run_in_process("migration.train", f"resume={fake}"),
    ):
        assert result.returncode != 0
        assert "is not a migration checkpoint" in result.stderr, result.stderr[-2000:]


def test_resume_refuses_to_change_what_the_run_trained(tiny_run):
    for override, field in (
        ("flow.A=0.2", "flow.A"),
        ("env.observe_goal=false", "env.observe_goal"),
    ):
        result = run_in_process("migration.train", f"resume={tiny_run}", override)
        assert result.returncode != 0
        assert field in result.stderr and "resumed run keeps its config" in result.stderr
        assert "Traceback" not in result.stderr


def test_a_non_finite_loss_stops_training_and_keeps_the_last_good_checkpoint(tmp_path, monkeypatch):
    from omegaconf import OmegaConf
    from tensordict import TensorDict

    from migration import schema
    from migration import train as training
    from migration.agents.sac import SACConfig
    from migration.flows.double_gyre import DoubleGyreConfig

    real_make_update, calls = training.make_update, {"n": 0}

    def make_update_that_diverges(loss, optimizers, cfg):
        real_update = real_make_update(loss, optimizers, cfg)

        def update(batch):
            calls["n"] += 1
            out = real_update(batch)
            if calls["n"] > 40:  # after the first checkpoint
                out = TensorDict({k: torch.full_like(v, float("nan")) for k, v in out.items()}, [])
            return out

        return update

    monkeypatch.setattr(training, "make_update", make_update_that_diverges)
    overrides = [o for o in RUN if not o.startswith("eval.")] + [
        "train.checkpoint_every_frames=1024"
    ]
    cfg = OmegaConf.merge(
        OmegaConf.structured(schema.TrainConfig(flow=DoubleGyreConfig(), agent=SACConfig())),
        OmegaConf.from_dotlist(overrides),
    )
    cfg = OmegaConf.to_object(cfg)
    cfg.eval.figures = False
    with pytest.raises(training.TrainingError, match="NaN or infinite"):
        training.train(cfg, tmp_path / "run")
    last = torch.load(tmp_path / "run" / "checkpoints" / "last.pt", weights_only=True)
    assert 0 < last["progress"]["updates"] <= 40
    assert all(torch.isfinite(v).all() for v in last["actor"].values())


def test_a_sweep_run_again_keeps_finished_jobs_and_continues_the_others(tmp_path):
    sweep = tmp_path / "sweep"
    tiny = [*TINY_TRAIN, "train.total_frames=1024", "eval.figures=false"]
    first = run_in_process("migration.train", "-m", *tiny, "seed=0,1", f"hydra.sweep.dir={sweep}")
    assert first.returncode == 0, first.stderr[-2000:]
    kept = (sweep / "0" / "eval" / "metrics.json").stat().st_mtime_ns
    config = (sweep / "0" / ".hydra" / "overrides.yaml").read_text()
    before = evaluation_columns(sweep / "1", "frames", "return")
    (sweep / "1" / "eval" / "metrics.json").unlink()  # as if stopped after its checkpoint
    again = [*tiny[:-2], "train.total_frames=2048", "eval.figures=false", "seed=0,1"]
    second = run_in_process(
        "migration.train", "-m", *again, f"hydra.sweep.dir={sweep}", "resume_jobs=true"
    )
    assert second.returncode == 0, second.stderr[-2000:]
    assert "job " in second.stdout and "is finished: its run is kept" in second.stdout
    assert (sweep / "0" / "eval" / "metrics.json").stat().st_mtime_ns == kept
    assert (sweep / "0" / ".hydra" / "overrides.yaml").read_text() == config  # as it started
    after = evaluation_columns(sweep / "1", "frames", "return")
    assert after[: len(before)] == before and int(after[-1]["frames"]) == 2048  # continued
    assert (sweep / "1" / "eval" / "metrics.json").is_file()
