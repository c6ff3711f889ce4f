"""Checkpoints and the replay buffer on disk: every file verified on load and refused by name
when damaged; a kill at any step of a checkpoint leaves a folder that resumes to the result of
an uninterrupted run."""

import json
import os
import shutil
import signal
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from migration.checkpoint import (
    CheckpointError,
    content_digest,
    file_record,
    load_buffer,
    load_checkpoint,
    one_adam_state,
    save_buffer,
    save_checkpoint,
    verify_file,
)
from migration.logs import read_evaluations
from migration.persistence import stored_config
from migration.run_folder import RunFolder
from tests.conftest import ROOT, TINY_TRAIN, run_in_process

OLD_RUN = Path(__file__).parent / "fixtures" / "run_before_restructure"


# ------------------------------------------------------------------------ checkpoint files
def test_a_checkpoint_round_trips_with_its_digest(tmp_path):
    payload = {"w": torch.randn(3, 4), "steps": torch.tensor(7), "n": 3, "x": [1.5, None]}
    save_checkpoint(tmp_path / "c.pt", payload)
    loaded = load_checkpoint(tmp_path / "c.pt")
    assert torch.equal(loaded["w"], payload["w"]) and loaded["n"] == 3
    assert content_digest(loaded) == content_digest({"format": loaded["format"], **payload})


def test_a_checkpoint_whose_content_was_changed_is_refused(tmp_path):
    save_checkpoint(tmp_path / "c.pt", {"w": torch.zeros(4)})
    raw = torch.load(tmp_path / "c.pt", weights_only=True)
    raw["w"][2] = 1.0  # one value changed, the digest kept: a flipped bit
    torch.save(raw, tmp_path / "c.pt")
    with pytest.raises(CheckpointError, match="does not match its digest"):
        load_checkpoint(tmp_path / "c.pt")


@pytest.mark.parametrize("keep", [0.5, 0.99, 0.0])
def test_a_truncated_checkpoint_is_refused(tmp_path, keep):
    save_checkpoint(tmp_path / "c.pt", {"w": torch.randn(1000)})
    size = (tmp_path / "c.pt").stat().st_size
    os.truncate(tmp_path / "c.pt", int(size * keep))
    with pytest.raises(CheckpointError, match="is not a migration checkpoint"):
        load_checkpoint(tmp_path / "c.pt")


def test_verify_file_refuses_another_size_another_hash_and_a_missing_file(tmp_path):
    path = tmp_path / "f"
    path.write_bytes(b"abcdef")
    record = file_record(path)
    verify_file(path, record)
    path.write_bytes(b"abcdeg")
    with pytest.raises(CheckpointError, match="SHA-256"):
        verify_file(path, record)
    path.write_bytes(b"abc")
    with pytest.raises(CheckpointError, match="3 bytes, not the 6 written"):
        verify_file(path, record)
    path.unlink()
    with pytest.raises(CheckpointError, match="missing"):
        verify_file(path, record)


# ---------------------------------------------------------------------------- replay buffer
def filled_buffer(transitions: int = 50) -> TensorDictReplayBuffer:
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(100))
    generator = torch.Generator().manual_seed(0)
    data = TensorDict(
        {
            "observation": torch.randn(transitions, 5, generator=generator),
            "next": {"reward": torch.randn(transitions, generator=generator)},
        },
        [transitions],
    )
    buffer.extend(data)
    return buffer


def saved_buffer(tmp_path) -> tuple[Path, dict]:
    directory = tmp_path / "buffer-50-abc"
    return directory, save_buffer(filled_buffer(), directory)


def test_the_buffer_round_trips_in_the_same_slots(tmp_path):
    directory, saved = saved_buffer(tmp_path)
    assert set(saved["files"]) >= {"meta.json", "observation.memmap", "next/reward.memmap"}
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(100))
    load_buffer(buffer, directory, saved)
    assert len(buffer) == 50
    original = filled_buffer().storage[:50]
    assert torch.equal(buffer.storage[:50]["observation"], original["observation"])
    assert torch.equal(buffer.storage[:50]["next", "reward"], original["next", "reward"])


@pytest.mark.parametrize(
    "damage, message",
    [
        ("truncate", "bytes, not the"),  # cut in half: never zero-filled back
        ("flip", "SHA-256"),
        ("meta", "SHA-256"),  # a corrupt meta.json
        ("delete", "missing"),
    ],
)
def test_a_damaged_buffer_file_is_refused_by_name(tmp_path, damage, message):
    directory, saved = saved_buffer(tmp_path)
    target = directory / ("meta.json" if damage == "meta" else "observation.memmap")
    size = target.stat().st_size
    if damage == "truncate":
        os.truncate(target, size // 2)
    elif damage == "flip":
        data = bytearray(target.read_bytes())
        data[size // 2] ^= 0xFF
        target.write_bytes(bytes(data))
    elif damage == "meta":
        target.write_text(target.read_text()[:-7] + "garbage")
    else:
        target.unlink()
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(100))
    with pytest.raises(CheckpointError, match=message) as refused:
        load_buffer(buffer, directory, saved)
    assert target.name in str(refused.value)
    if damage == "truncate":
        assert target.stat().st_size == size // 2, "the damaged file was repaired"


@pytest.mark.parametrize("damage", ["truncate", "meta"])
def test_an_old_buffer_without_records_is_still_refused_when_damaged(tmp_path, damage):
    """Buffers written before the records existed: a short memory map or unreadable metadata
    is refused, not zero-filled or ended in a traceback."""
    directory, saved = saved_buffer(tmp_path)
    del saved["files"]
    if damage == "truncate":
        os.truncate(directory / "observation.memmap", 100)
    else:
        (directory / "meta.json").write_text("{not json")
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(100))
    with pytest.raises(CheckpointError, match="damaged|not a readable replay buffer"):
        load_buffer(buffer, directory, saved)


def test_checkpoints_from_before_the_records_still_load():
    saved = load_checkpoint(OLD_RUN / "checkpoints" / "last.pt")
    assert "files" not in saved["buffer"] and saved["progress"]["frames"] == 1536


def test_an_adam_each_for_actor_critics_and_alpha_resumes_as_the_one_adam():
    """Checkpoints from before one Adam stepped every SAC parameter hold an Adam each for the
    actor, the critics and alpha: each parameter gets its own moments and step count back."""
    torch.manual_seed(0)
    shapes = {"actor": [(3, 2), (3,)], "qvalue": [(4,)], "alpha": [()]}
    groups = {name: [torch.nn.Parameter(torch.randn(s)) for s in ss] for name, ss in shapes.items()}
    parameters = [p for ps in groups.values() for p in ps]
    each = {name: torch.optim.Adam(ps, lr=1e-3) for name, ps in groups.items()}

    def step(name: str) -> None:
        for p in groups[name]:
            p.grad = torch.randn_like(p)
        each[name].step()

    for name in ("actor", "qvalue", "alpha", "qvalue"):  # the critics' Adam steps twice
        step(name)
    one = torch.optim.Adam(parameters, lr=1e-3)
    one.load_state_dict(
        one_adam_state({name: opt.state_dict() for name, opt in each.items()})["sac"]
    )
    for name, optimizer in each.items():
        for p in groups[name]:
            for key in ("step", "exp_avg", "exp_avg_sq"):
                assert torch.equal(one.state[p][key], optimizer.state[p][key])
    assert one.state[groups["qvalue"][0]]["step"] == 2
    already_one = {"sac": one.state_dict()}
    assert one_adam_state(already_one) is already_one


# ------------------------------------------------------------ a damaged run folder, end to end
def copy_run(run: Path, tmp_path) -> Path:
    copy = tmp_path / "copy"
    shutil.copytree(run, copy)
    return copy


def live_buffer(run: Path) -> Path:
    return run / "checkpoints" / torch.load(run / "checkpoints" / "last.pt")["buffer"]["dir"]


@pytest.mark.parametrize("damage", ["buffer", "checkpoint"])
def test_resuming_a_damaged_folder_is_refused_in_one_line_with_status_2(tiny_run, tmp_path, damage):
    run = copy_run(tiny_run, tmp_path)
    target = (
        live_buffer(run) / "observation.memmap"
        if damage == "buffer"
        else run / "checkpoints" / "last.pt"
    )
    size = target.stat().st_size
    os.truncate(target, size // 2)
    result = run_in_process(
        "migration.train", f"resume={run}", "train.total_frames=4096", timeout=60
    )
    assert result.returncode == 2, result.stderr[-2000:]
    lines = [line for line in result.stderr.splitlines() if line.startswith("error:")]
    assert len(lines) == 1 and target.name in lines[0], result.stderr[-2000:]
    assert "Traceback" not in result.stderr
    assert target.stat().st_size == size // 2  # refused, not repaired


def test_a_policy_of_other_network_sizes_is_refused_by_name(tiny_run, tmp_path):
    from migration import build

    run = RunFolder(copy_run(tiny_run, tmp_path))
    cfg = stored_config(run)
    cfg.agent.hidden_sizes = [8, 8]
    env = build.make_start_env(cfg, build.make_flow(cfg.flow))
    with pytest.raises(CheckpointError, match="does not fit this configuration"):
        build.load_policy(cfg, env, run.checkpoint("best.pt"))


# ------------------------------------------------------------------ a kill at every step
# Checkpoints at 1024 and 2048 frames; the kills land in the one at 2048, which has a
# checkpoint before it.
KILL_RUN = [*TINY_TRAIN, "train.total_frames=2048", "eval.figures=false"]
SAVE_STEPS = ["buffer written", "last.pt written", "last.pt committed", "old buffers removed"]
KILLED = 86  # the exit status of a process killed at a step

# Runs `migration.train` in forked children of one interpreter (imports paid once): each child
# replaces `checkpoint_step` to exit at the given step, or sends itself SIGTERM in the setup or
# the final evaluation, then the folder is resumed. Prints the exit statuses as JSON.
DRIVER = """
import json, os, runpy, signal, sys
import migration.build as build
import migration.checkpoint as checkpoint
import migration.evaluate as evaluation
import migration.train  # imported once, run afresh as __main__ in each child

def child(argv, kill=None, sigterm=None):
    pid = os.fork()
    if pid:
        return os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1])
    code = 1
    try:
        if kill:
            step, occurrence = kill
            seen = []
            def kill_here(name):
                seen.extend([name] if name == step else [])
                if len(seen) == occurrence:
                    os._exit(plan["killed"])
            checkpoint.checkpoint_step = kill_here
        if sigterm:  # sent to itself on entering the final evaluation, or the setup
            module, name = (evaluation, "evaluate_run") if sigterm == "final eval" else (
                build, "make_flow")
            original = getattr(module, name)
            def signalled(*args):
                os.kill(os.getpid(), signal.SIGTERM)
                return original(*args)
            setattr(module, name, signalled)
        sys.argv = ["migration/train.py", *argv]
        runpy.run_module("migration.train", run_name="__main__", alter_sys=True)
        code = 0
    except SystemExit as exit:
        code = exit.code if isinstance(exit.code, int) else 1
    finally:
        os._exit(code)

plan = json.loads(sys.argv[1])
codes = {}
for name, spec in plan["runs"].items():
    first = child([*plan["overrides"], f"hydra.run.dir={spec['dir']}"], spec.get("kill"),
                  spec.get("sigterm"))
    codes[name] = [first]
    if spec.get("resume"):
        codes[name].append(child([f"resume={spec['dir']}"]))
print(json.dumps(codes))
"""


def scalars(run: Path) -> list[tuple[str, int, float]]:
    """Every TensorBoard scalar the run folder holds, as written (duplicates kept)."""
    from tensorboard.backend.event_processing.event_file_loader import LegacyEventFileLoader

    found = []
    for path in sorted((run / "tensorboard").rglob("events.out.tfevents.*")):
        for event in LegacyEventFileLoader(str(path)).Load():
            for value in event.summary.value:
                found.append((value.tag, event.step, value.simple_value))
    return found


def outcome(run: Path) -> dict:
    """What a finished run ends with, without wall-clock figures."""
    last = torch.load(run / "checkpoints" / "last.pt", weights_only=True)
    timing = {"wall_time", "unix_time"}
    evaluations = [
        {k: v for k, v in row.items() if k not in timing and not k.endswith("_s")}
        for row in read_evaluations(run / "evaluations.csv")
    ]
    buffer = TensorDict.load_memmap(run / "checkpoints" / last["buffer"]["dir"])
    return {
        "progress": last["progress"],
        "buffer": buffer["observation"],
        "episodes": (run / "episodes.csv").read_text(),
        "evaluations": repr(evaluations),  # NaN angle correlations compare as text
        "metrics": json.loads((run / "eval" / "metrics.json").read_text()),
        "scalars": repr(sorted(scalars(run))),  # NaN compares as text
        "actor": last["actor"],
    }


@pytest.fixture(scope="module")
def killed_runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("kills")
    runs = {"reference": {"dir": str(root / "reference")}}
    for step in SAVE_STEPS:
        name = step.replace(" ", "_")
        runs[name] = {"dir": str(root / name), "kill": [step, 2], "resume": True}
    runs["sigterm"] = {"dir": str(root / "sigterm"), "sigterm": "final eval", "resume": True}
    runs["sigterm_in_setup"] = {"dir": str(root / "setup"), "sigterm": "setup"}
    plan = {"overrides": KILL_RUN, "runs": runs, "killed": KILLED}
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    result = subprocess.run(
        [sys.executable, "-c", DRIVER, json.dumps(plan)],
        cwd=ROOT, capture_output=True, text=True, timeout=600, env=env,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    codes = json.loads(result.stdout.strip().splitlines()[-1])
    return {name: Path(spec["dir"]) for name, spec in runs.items()}, codes, result.stderr


def assert_same(resumed: dict, reference: dict) -> None:
    for key in ("progress", "episodes", "evaluations", "metrics", "scalars"):
        assert resumed[key] == reference[key], key
    assert torch.equal(resumed["buffer"], reference["buffer"])
    for name, tensor in reference["actor"].items():
        assert torch.equal(resumed["actor"][name], tensor), name


@pytest.mark.parametrize("step", SAVE_STEPS)
def test_a_kill_at_any_step_of_a_checkpoint_resumes_to_the_uninterrupted_result(killed_runs, step):
    runs, codes, stderr = killed_runs
    name = step.replace(" ", "_")
    assert codes[name] == [KILLED, 0], (codes, stderr[-3000:])
    run = runs[name]
    assert_same(outcome(run), outcome(runs["reference"]))
    assert not list(run.rglob("*.tmp")), "a temporary file was left behind"
    assert [p.name for p in RunFolder(run).buffer_dirs()] == [live_buffer(run).name]


def test_no_tensorboard_step_is_written_twice_across_a_resume(killed_runs):
    """Scalars the killed process wrote after its checkpoint are cut from its event file, so
    the event files of both processes hold each (tag, step) as often as one whole run does
    (several episodes may end at one frame)."""
    runs, _, _ = killed_runs
    reference = Counter((tag, step) for tag, step, _ in scalars(runs["reference"]))
    for name in ("buffer_written", "last.pt_written", "last.pt_committed"):
        assert len(list((runs[name] / "tensorboard").rglob("events.*"))) == 2  # two processes
        assert Counter((tag, step) for tag, step, _ in scalars(runs[name])) == reference, name


def test_sigterm_in_the_final_evaluation_exits_in_one_line_and_resumes(killed_runs):
    runs, codes, stderr = killed_runs
    assert codes["sigterm"] == [128 + signal.SIGTERM, 0], (codes, stderr[-3000:])
    lines = [line for line in stderr.splitlines() if line.startswith("SIGTERM: stopped before the")]
    assert lines == [
        f"SIGTERM: stopped before the run was complete; its last checkpoint is whole; "
        f"resume with: python -m migration.train resume={runs['sigterm']}"
    ]
    assert_same(outcome(runs["sigterm"]), outcome(runs["reference"]))


def test_a_policy_checkpoint_in_place_of_the_training_state_is_refused(tiny_run, tmp_path):
    from migration import train as training

    run = copy_run(tiny_run, tmp_path)
    shutil.copy(run / "checkpoints" / "best.pt", run / "checkpoints" / "last.pt")
    cfg = stored_config(RunFolder(run))
    with pytest.raises(CheckpointError, match="is not a training state"):
        training.train(cfg, run, resume=True)


def test_sigterm_while_setting_up_exits_in_one_line_and_leaves_no_folder(killed_runs):
    runs, codes, stderr = killed_runs
    assert codes["sigterm_in_setup"] == [128 + signal.SIGTERM], (codes, stderr[-3000:])
    assert "SIGTERM: stopped before any checkpoint; nothing to resume" in stderr.splitlines()
    assert not runs["sigterm_in_setup"].exists()
