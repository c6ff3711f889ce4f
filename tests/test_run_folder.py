"""The run folder: one module owns its layout; folders written before the layout had an owner
still evaluate and resume."""

import json
import shutil
from pathlib import Path

import pytest
import torch

from migration.evaluate import evaluate_run
from migration.run_folder import (
    EVALUATION_COLUMNS,
    EvaluationLog,
    RunFolder,
    read_evaluations,
)
from tests.conftest import ROOT, run_module

# A tiny double-gyre run (8 agents, 1536 frames, 8x8 networks) written by the code before the
# run folder had one owner and before evaluations.csv had its per-phase columns.
OLD_RUN = Path(__file__).parent / "fixtures" / "run_before_restructure"


@pytest.fixture
def old_run(tmp_path) -> Path:
    run_dir = tmp_path / "old"
    shutil.copytree(OLD_RUN, run_dir)
    return run_dir


def test_a_run_folder_from_before_evaluates(old_run):
    stored = json.loads((old_run / "eval" / "metrics.json").read_text())
    metrics = evaluate_run(old_run)
    assert metrics["checkpoint"] == "best.pt"
    assert metrics["return"] == pytest.approx(stored["return"], abs=1e-6)
    assert metrics["outcomes"] == ["timeout"] and metrics["energy_ratio"] is None


def test_a_run_folder_from_before_resumes(old_run):
    result = run_module("migration.train", f"resume={old_run}", "train.total_frames=2048")
    assert result.returncode == 0, result.stderr[-2000:]
    last = torch.load(old_run / "checkpoints" / "last.pt", weights_only=True)
    assert last["progress"]["frames"] == 2048
    rows = read_evaluations(old_run / "evaluations.csv")
    assert [r["frames"] for r in rows] == [512, 1024, 1536, 2048]
    assert rows[0]["update_s"] is None and rows[-1]["update_s"] > 0  # old rows kept as they were
    assert (old_run / ".hydra" / "resumed" / "config.yaml").is_file()


def test_evaluations_round_trip_and_resume_cuts_at_the_checkpoint(tmp_path):
    log = EvaluationLog(tmp_path / "evaluations.csv")
    for frames in (100, 200, 300):
        log.add({"frames": frames, "updates": frames // 10, "return": -1.5, "solved": frames > 200})
    rows = read_evaluations(log.path)
    assert [r["frames"] for r in rows] == [100, 200, 300]
    assert [r["solved"] for r in rows] == [False, False, True]
    assert rows[0]["energy_ratio"] is None and rows[0]["return"] == -1.5
    assert list(rows[0]) == list(EVALUATION_COLUMNS)
    resumed = EvaluationLog(log.path)
    resumed.load(up_to_frame=200)
    assert len(resumed.rows) == 2


def test_evaluating_another_checkpoint_writes_its_own_folder(tmp_path):
    run = RunFolder(tmp_path)
    assert run.eval_dir("best.pt", final="best.pt") == tmp_path / "eval"
    assert run.eval_dir("last.pt", final="best.pt") == tmp_path / "eval-last"


def test_only_the_run_folder_module_names_the_layout():
    names = ('"last.pt"', '"best.pt"', '"solved.pt"', '"episodes.csv"', '"evaluations.csv"')
    owners = {ROOT / "migration" / "run_folder.py"}
    offenders = [
        f"{path.relative_to(ROOT)}: {name}"
        for path in (ROOT / "migration").rglob("*.py")
        if path not in owners
        for name in names
        if name in path.read_text()
    ]
    assert not offenders, offenders
