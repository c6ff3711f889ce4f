"""A run folder someone sends is untrusted input: nothing in it runs, nothing it names is written
outside it, its config cannot be swapped under its checkpoint, its interpolations are never
resolved, and a refused start removes only what that start created."""

import json
import os
import pickle
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
import yaml

from migration.checkpoint import CHECKPOINT_FORMAT, file_record, save_checkpoint
from migration.run_folder import RunFolder
from tests.conftest import ROOT, TINY_TRAIN, run_in_process


@pytest.fixture
def received(tiny_run, tmp_path) -> Path:
    """A copy of a finished tiny run, as a colleague would send it."""
    copy = tmp_path / "received"
    shutil.copytree(tiny_run, copy)
    return copy


def last_checkpoint(run: Path) -> dict:
    data = torch.load(run / "checkpoints" / "last.pt", weights_only=True)
    assert data.pop("format") == CHECKPOINT_FORMAT
    data.pop("content_sha256")
    return data


def rewrite_checkpoint(run: Path, data: dict) -> None:
    """What a sender who crafts a folder does: every record and digest recomputed."""
    save_checkpoint(run / "checkpoints" / "last.pt", data)


def set_config(run: Path, key: str, value) -> None:
    path = run / ".hydra" / "config.yaml"
    config = yaml.safe_load(path.read_text())
    node = config
    *parents, leaf = key.split(".")
    for name in parents:
        node = node[name]
    node[leaf] = value
    path.write_text(yaml.safe_dump(config))


class Marker:
    """An object whose unpickling writes a file: proof that code from the folder ran."""

    def __init__(self, path: Path):
        self.path = path

    def __reduce__(self):
        return (Path.write_text, (self.path, "code from the folder ran"))


# ------------------------------------------------------------------ nothing in it executes
def test_a_pickle_in_a_replay_buffer_is_refused_and_never_runs(received, tmp_path):
    marker = tmp_path / "ran.txt"
    data = last_checkpoint(received)
    buffer = received / "checkpoints" / data["buffer"]["dir"]
    meta = json.loads((buffer / "meta.json").read_text())
    meta["note"] = {"type": "NonTensorData"}  # tensordict unpickles such an entry on load
    (buffer / "meta.json").write_text(json.dumps(meta))
    (buffer / "note").mkdir()
    (buffer / "note" / "meta.json").write_text(json.dumps({"_is_non_tensor": True}))
    (buffer / "note" / "other.pickle").write_bytes(pickle.dumps(Marker(marker)))
    files = {
        path.relative_to(buffer).as_posix(): file_record(path)
        for path in sorted(buffer.rglob("*"))
        if path.is_file()
    }
    data["buffer"]["files"] = files
    rewrite_checkpoint(received, data)

    result = run_in_process("migration.train", f"resume={received}")
    assert result.returncode == 2, result.stderr[-2000:]
    assert "entry 'note' is not a plain CPU tensor" in result.stderr
    assert result.stderr.count("\n") == 1
    assert not marker.exists()


def test_a_buffer_read_back_without_tensordict_is_the_one_written(received):
    """The pickle-free reader gives the arrays TensorDict's own loader gives, keys in order."""
    from tensordict import TensorDict

    from migration.checkpoint import read_tensor_folder

    buffer = received / "checkpoints" / last_checkpoint(received)["buffer"]["dir"]
    ours, theirs = read_tensor_folder(buffer), TensorDict.load_memmap(buffer)
    assert list(ours.keys(True, True)) == list(theirs.keys(True, True))
    for key in theirs.keys(True, True):
        assert torch.equal(ours[key], theirs[key]) and ours[key].dtype == theirs[key].dtype


# --------------------------------------------------------- nothing it names is written outside
@pytest.mark.parametrize("name", ["../outside", "/tmp/elsewhere", "buffer/../../x"])
def test_a_stored_buffer_folder_outside_the_run_is_refused(received, name):
    data = last_checkpoint(received)
    data["buffer"]["dir"] = name
    rewrite_checkpoint(received, data)
    result = run_in_process("migration.train", f"resume={received}")
    assert result.returncode == 2
    assert "is not a file name inside" in result.stderr and result.stderr.count("\n") == 1


def test_stored_file_names_of_a_buffer_outside_it_are_refused(received, tmp_path):
    outside = tmp_path / "secret.txt"
    outside.write_text("x")
    data = last_checkpoint(received)
    data["buffer"]["files"] = {"../../../secret.txt": file_record(outside)}
    rewrite_checkpoint(received, data)
    result = run_in_process("migration.train", f"resume={received}")
    assert result.returncode == 2 and "is not a file name inside" in result.stderr


def test_stored_hydra_file_names_are_never_written(received, tmp_path):
    """A refused fresh start into a run puts back Hydra's files as they were on disk; the
    names a checkpoint stores are never written anywhere."""
    target = tmp_path / "pwned.yaml"
    data = last_checkpoint(received)
    data["hydra_files"] = {f"../../../{target.name}": "x: 1\n", str(target): "x: 1\n"}
    rewrite_checkpoint(received, data)
    before = (received / ".hydra" / "config.yaml").read_bytes()
    result = run_in_process("migration.train", *TINY_TRAIN, f"hydra.run.dir={received}")
    assert result.returncode == 2 and "a folder holding no training run" in result.stderr
    assert not target.exists()
    assert (received / ".hydra" / "config.yaml").read_bytes() == before


@pytest.mark.parametrize("command", ["evaluate", "resume"])
def test_a_symlinked_output_folder_is_refused_and_nothing_outside_is_written(
    received, tmp_path, command
):
    outside = tmp_path / "outside"
    outside.mkdir()
    shutil.rmtree(received / "eval")
    (received / "eval").symlink_to(outside)
    if command == "evaluate":
        result = run_in_process("migration.evaluate", str(received))
        assert result.returncode == 1
    else:
        result = run_in_process("migration.train", f"resume={received}")
        assert result.returncode == 2
    assert "holds a symbolic link (eval -> " in result.stderr
    assert result.stderr.count("\n") == 1
    assert list(outside.iterdir()) == []


def test_a_lock_file_that_is_a_link_is_refused_before_it_is_opened(received, tmp_path):
    victim = tmp_path / "user-file.txt"
    victim.write_text("the user's own words")
    (received / ".writer.lock").unlink(missing_ok=True)
    (received / ".writer.lock").symlink_to(victim)
    result = run_in_process("migration.evaluate", str(received))
    assert result.returncode == 1 and "symbolic link" in result.stderr
    assert victim.read_text() == "the user's own words"  # the lock would have truncated it


# ------------------------------------------------- the config under a checkpoint cannot be swapped
def test_a_config_swapped_under_its_checkpoint_is_refused_by_field(received):
    set_config(received, "flow.A", 0.5)
    before = (received / "checkpoints" / "last.pt").read_bytes()
    for module, args, status in [
        ("migration.train", [f"resume={received}"], 2),
        ("migration.evaluate", [str(received)], 1),
    ]:
        result = run_in_process(module, *args)
        assert result.returncode == status, result.stderr[-2000:]
        assert result.stderr.startswith("error: flow.A=0.5 is not allowed: 0.1, as ")
        assert "was changed under its checkpoint" in result.stderr
        assert result.stderr.count("\n") == 1
    assert (received / "checkpoints" / "last.pt").read_bytes() == before


def test_what_a_resume_may_override_is_not_compared(received):
    set_config(received, "train.total_frames", 999_999)  # as a resume with more frames leaves it
    result = run_in_process("migration.evaluate", str(received))
    assert result.returncode == 0, result.stderr[-2000:]


@pytest.mark.parametrize(
    "text, message",
    [
        ("", "is not a readable config (not a mapping of fields)"),
        ("[1, 2", "is not a readable config ("),
        ("- a\n- b\n", "is not a readable config (not a mapping of fields)"),
    ],
)
def test_a_damaged_stored_config_is_refused_in_one_line(received, text, message):
    (received / ".hydra" / "config.yaml").write_text(text)
    result = run_in_process("migration.evaluate", str(received))
    assert result.returncode == 1 and message in result.stderr
    assert result.stderr.count("\n") == 1


def test_a_stored_config_out_of_range_is_refused_as_a_fresh_one_would_be(received):
    set_config(received, "eval.validation_episodes", 0)
    result = run_in_process("migration.evaluate", str(received))
    assert result.returncode == 1
    assert result.stderr.startswith("error: eval.validation_episodes=0 is not allowed")


# ------------------------------------------------------------- interpolations are never resolved
@pytest.mark.parametrize("command", ["evaluate", "resume"])
def test_an_interpolation_in_a_received_config_is_refused_not_resolved(
    received, monkeypatch, command
):
    monkeypatch.setenv("MIGRATION_TEST_SECRET", "hunter2")
    set_config(received, "env.time_bonus", "${oc.env:MIGRATION_TEST_SECRET}")
    if command == "evaluate":
        result = run_in_process("migration.evaluate", str(received))
    else:
        result = run_in_process("migration.train", f"resume={received}")
    assert result.returncode in (1, 2)
    assert "env.time_bonus='${oc.env:MIGRATION_TEST_SECRET}' is not allowed: a value" in (
        result.stderr
    )
    assert "hunter2" not in result.stdout + result.stderr


def test_a_new_run_stores_its_config_resolved(tiny_run):
    text = (tiny_run / ".hydra" / "config.yaml").read_text()
    assert "${" not in text
    assert yaml.safe_load(text)["train"]["threads"] == 1


# ------------------------------------------------- a refusal removes only what it created
def test_a_refused_start_into_a_users_folder_leaves_the_users_files(tmp_path):
    folder = tmp_path / "mine"
    (folder / ".hydra").mkdir(parents=True)
    (folder / ".hydra" / "notes.txt").write_text("my notes")
    (folder / ".hydra" / "config.yaml").write_text("my: config\n")
    result = run_in_process("migration.train", "seed=-1", f"hydra.run.dir={folder}")
    assert result.returncode == 2
    assert sorted(p.name for p in (folder / ".hydra").iterdir()) == ["config.yaml", "notes.txt"]
    assert (folder / ".hydra" / "config.yaml").read_text() == "my: config\n"  # put back
    assert sorted(p.name for p in folder.iterdir()) == [".hydra"]


def test_a_refused_resume_of_a_users_folder_leaves_it_as_it_was(tmp_path):
    folder = tmp_path / "mine"
    (folder / ".hydra").mkdir(parents=True)
    (folder / ".hydra" / "config.yaml").write_text("my: config\n")
    (folder / "data.csv").write_text("1,2\n")
    result = run_in_process("migration.train", f"resume={folder}")
    assert result.returncode == 2
    assert "a training run folder with a checkpoint" in result.stderr
    found = sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*"))
    assert found == [".hydra", ".hydra/config.yaml", "data.csv"]


def test_a_refused_fresh_start_leaves_no_folder(tmp_path):
    folder = tmp_path / "new"
    result = run_in_process("migration.train", "seed=-1", f"hydra.run.dir={folder}")
    assert result.returncode == 2 and not folder.exists()


@pytest.mark.parametrize("kind", ["missing", "file"])
def test_resuming_a_path_that_is_no_folder_is_refused_in_one_line(tmp_path, kind):
    path = tmp_path / "there"
    if kind == "file":
        path.write_text("")
    result = run_in_process("migration.train", f"resume={path}")
    assert result.returncode == 2
    assert result.stderr == (
        f"error: resume={str(path)!r} is not allowed: an existing training run folder "
        f"({'a file' if kind == 'file' else 'missing'})\n"
    )
    assert path.exists() == (kind == "file")


HOLD_LOCK = """
import sys, time
from migration.run_folder import RunFolder
with RunFolder(sys.argv[1]).writer_lock():
    print("held", flush=True)
    time.sleep(60)
"""


def test_a_refused_second_resume_leaves_the_running_ones_files(received):
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLD_LOCK, str(received)],
        cwd=ROOT, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert holder.stdout.readline().strip() == "held"
        resumed = received / ".hydra" / "resumed"
        (resumed / "running").mkdir(parents=True)
        (resumed / "running" / "config.yaml").write_text("the running start's\n")
        result = run_in_process("migration.train", f"resume={received}")
        assert result.returncode == 2 and "is in use by process" in result.stderr
        assert [p.name for p in resumed.iterdir()] == ["running"]
        assert (resumed / "running" / "config.yaml").read_text() == "the running start's\n"
    finally:
        holder.kill()
        holder.wait()


def test_each_resumed_start_keeps_its_own_hydra_files(received):
    for frames in (3584, 4096):
        result = run_in_process(
            "migration.train", f"resume={received}", f"train.total_frames={frames}"
        )
        assert result.returncode == 0, result.stderr[-2000:]
        time.sleep(0.01)
    starts = sorted((received / ".hydra" / "resumed").iterdir())
    assert len(starts) == 2
    overrides = [yaml.safe_load((s / "overrides.yaml").read_text()) for s in starts]
    assert [o[-1] for o in overrides] == ["train.total_frames=3584", "train.total_frames=4096"]


# ------------------------------------------------------------------------ a sweep goes on
def test_a_sweep_job_that_fails_for_any_reason_writes_failed_json(tmp_path, monkeypatch):
    from migration import build

    def out_of_memory(*args):
        raise RuntimeError("[enforce fail at alloc_cpu.cpp:121] DefaultCPUAllocator: not enough")

    monkeypatch.setattr(build, "make_flow", out_of_memory)
    sweep = tmp_path / "sweep"
    result = run_in_process(
        "migration.train", "-m", *TINY_TRAIN, "seed=0,1", f"hydra.sweep.dir={sweep}"
    )
    assert result.returncode == 0, result.stderr[-2000:]
    for job in ("0", "1"):
        failed = json.loads((sweep / job / "failed.json").read_text())
        assert failed["type"] == "RuntimeError" and "DefaultCPUAllocator" in failed["error"]


def test_a_run_folder_records_no_link_and_no_pickle_after_training(tiny_run):
    """What the project itself writes passes its own checks: no link, no pickle file."""
    names = [p.name for p in tiny_run.rglob("*")]
    assert not any(p.is_symlink() for p in tiny_run.rglob("*"))
    assert not any(name.endswith((".pickle", ".pkl")) for name in names)
    assert os.path.isfile(RunFolder(tiny_run).last)


def test_a_folder_of_an_earlier_version_with_its_own_threads_interpolation_still_evaluates(
    received,
):
    """Earlier versions stored train.threads as conf/train.yaml writes it; that one
    interpolation is taken from the checkpoint instead of being resolved or refused."""
    set_config(received, "train.threads", "${oc.decode:${oc.env:MIGRATION_THREADS,2}}")
    result = run_in_process("migration.evaluate", str(received), "eval.figures=false")
    assert result.returncode == 0, result.stderr[-2000:]


def test_a_folder_this_user_cannot_write_is_refused_in_one_line(received, monkeypatch):
    """(As root, permissions refuse nothing: the check is made to fail here instead.)"""
    real_access = os.access
    monkeypatch.setattr(
        os,
        "access",
        lambda path, mode: False if Path(path) == received else real_access(path, mode),
    )
    result = run_in_process("migration.evaluate", str(received))
    assert result.returncode == 1
    assert result.stderr == f"error: {received} is not writable by this user: nothing written\n"


def test_an_output_path_that_cannot_be_written_is_one_line(received):
    shutil.rmtree(received / "eval")
    (received / "eval").write_text("a file where a folder goes")
    result = run_in_process("migration.evaluate", str(received))
    assert result.returncode == 1 and result.stderr.count("\n") == 1
    assert result.stderr.startswith("error: [Errno") and "eval" in result.stderr
