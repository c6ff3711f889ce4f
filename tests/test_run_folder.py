"""The run folder: one module owns its layout; folders written before the layout had an owner
still evaluate and resume."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from migration.evaluate import evaluate_run
from migration.logs import (
    EVALUATION_COLUMNS,
    EvaluationLog,
    cut_tensorboard_events,
    read_evaluations,
)
from migration.persistence import discard_beyond_checkpoint
from migration.run_folder import RunFolder
from tests.conftest import ROOT, run_in_process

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
    # its evaluation then, from the paper's start, is now the test set's first episode
    start = metrics["paper_start"]
    assert start["return"] == pytest.approx(stored["return"], abs=1e-6)
    assert start["outcomes"] == ["timeout"] and start["energy_ratio"] is None
    assert metrics["episodes"] == 101 and metrics["validation"]["episodes"] == 1


def test_a_run_folder_from_before_resumes(old_run):
    result = run_in_process("migration.train", f"resume={old_run}", "train.total_frames=2048")
    assert result.returncode == 0, result.stderr[-2000:]
    last = torch.load(old_run / "checkpoints" / "last.pt", weights_only=True)
    assert last["progress"]["frames"] == 2048
    rows = read_evaluations(old_run / "evaluations.csv")
    assert [r["frames"] for r in rows] == [512, 1024, 1536, 2048]
    assert rows[0]["update_s"] is None and rows[-1]["update_s"] > 0  # old rows kept as they were
    assert len(list((old_run / ".hydra" / "resumed").glob("*/config.yaml"))) == 1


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


def test_a_run_folder_from_before_reports_no_energy_without_an_arrival(old_run):
    """A policy that never arrives has no naive twin to compare with: no energy figure at all,
    rather than a good-looking ratio."""
    metrics = evaluate_run(old_run)
    assert metrics["success_rate"] == 0
    for key in (
        "arrival_time",
        "E_propel_smart",
        "E_propel_naive",
        "energy_ratio",
        "energy_ratio_median",
        "energy_ratio_quartiles",
        "E_total_smart",
        "E_total_naive",
    ):
        assert metrics[key] is None, key


# ------------------------------------------------------------------------------ one writer
LOCK_FROM_ANOTHER_PROCESS = """
import sys
from migration.run_folder import RunFolder, RunFolderBusy
try:
    with RunFolder(sys.argv[1]).writer_lock():
        print("acquired")
except RunFolderBusy as error:
    print(error)
"""


def lock_from_another_process(folder: Path) -> str:
    result = subprocess.run(
        [sys.executable, "-c", LOCK_FROM_ANOTHER_PROCESS, str(folder)],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-2000:]
    return result.stdout.strip()


def test_the_writer_lock_refuses_another_process_naming_the_holder(tmp_path):
    run = RunFolder(tmp_path / "run")
    with run.writer_lock():
        assert run.pid_file.read_text().strip() == str(os.getpid())
        with run.writer_lock():  # the holder may take it again (training, then its evaluation)
            assert run.pid_file.is_file()
        assert run.pid_file.is_file()
        refusal = lock_from_another_process(run.root)
        assert refusal == (
            f"{run.root} is in use by process {os.getpid()} (a training or an evaluation "
            "writing into it); wait for it to end or stop it"
        )
    assert not run.pid_file.exists()
    assert lock_from_another_process(run.root) == "acquired"


def test_a_stale_pid_file_of_a_killed_holder_does_not_lock_the_folder(tmp_path):
    run = RunFolder(tmp_path / "run")
    run.root.mkdir()
    run.pid_file.write_text("999999\n")  # the holder was killed: the OS released its lock
    with run.writer_lock():
        assert run.pid_file.read_text().strip() == str(os.getpid())


# ------------------------------------------------------------- leftovers of a killed process
def write_scalars(folder: Path, steps: range) -> None:
    from torch.utils.tensorboard import SummaryWriter

    writer = SummaryWriter(str(folder))
    for step in steps:
        writer.add_scalar("x", float(step), step)
    writer.close()


def scalar_steps(folder: Path) -> list[int]:
    from tensorboard.backend.event_processing.event_file_loader import LegacyEventFileLoader

    return [
        event.step
        for path in sorted(folder.glob("events.out.tfevents.*"))
        for event in LegacyEventFileLoader(str(path)).Load()
        if event.HasField("summary")
    ]


def test_discard_beyond_checkpoint_removes_what_a_killed_process_left(tmp_path):
    run = RunFolder(tmp_path / "run")
    live, orphan = run.checkpoints / "buffer-100-aaaa", run.checkpoints / "buffer-200-bbbb"
    for folder in (live, orphan, run.root / "eval"):
        folder.mkdir(parents=True)
    leftovers = [run.checkpoints / ".last.pt.x1y2.tmp", run.root / "eval" / ".metrics.json.q.tmp"]
    for path in leftovers:
        path.write_bytes(b"half")
    (live / "meta.json").write_text("{}")
    write_scalars(run.tensorboard_events, range(0, 300, 10))
    (events,) = run.tensorboard_events.glob("events.*")
    with open(events, "ab") as file:
        file.write(b"\x10\x00\x00")  # a record cut short by the kill

    discard_beyond_checkpoint(run, 100, live)
    assert not any(path.exists() for path in leftovers)
    assert run.buffer_dirs() == [live] and (live / "meta.json").is_file()
    assert scalar_steps(run.tensorboard_events) == list(range(0, 101, 10))


def test_tensorboard_events_within_the_checkpoint_are_left_as_they_are(tmp_path):
    write_scalars(tmp_path, range(5))
    (events,) = tmp_path.glob("events.*")
    before = events.read_bytes(), events.stat().st_mtime_ns
    cut_tensorboard_events(events, up_to_step=4)
    assert (events.read_bytes(), events.stat().st_mtime_ns) == before


@pytest.mark.parametrize(
    "log, text, line",
    [
        ("episodes.csv", "frame,return,outcome,arrival_time,E_propel,released_at_start\n"
                         "16,-1.5,timeout,,0.2,1\n32,-1.5,time", 3),  # cut short by hand
        ("episodes.csv", "frame,return,outcome,arrival_time,E_propel,released_at_start\n"
                         "x,y,timeout,,0.2,1\n", 2),
        ("evaluations.csv", "frames,updates,return\n100,10,-1.5\n200,abc,-1.0\n", 3),
    ],
)  # fmt: skip
def test_a_log_that_does_not_parse_is_refused_naming_the_line(tmp_path, log, text, line):
    from migration.checks import DamagedFileError
    from migration.logs import EpisodeLog

    path = tmp_path / log
    path.write_text(text)
    with pytest.raises(DamagedFileError, match=rf"{log} is damaged at line {line} "):
        if log == "episodes.csv":
            EpisodeLog(path).load(up_to_frame=10**9)
        else:
            EvaluationLog(path).load(up_to_frame=10**9)
