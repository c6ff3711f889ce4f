"""Prioritized replay: draws in proportion to the priorities, weights, checkpoints, resume
(the ranges of its two exponents: tests/test_schema.py)."""

import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from migration.agents.replay import BLOCK, PrioritizedSampler, update_priorities
from migration.checkpoint import load_buffer, save_buffer
from tests.conftest import TINY_TRAINING, evaluation_columns, run_in_process

ALPHA, BETA = 0.5, 0.4


def prioritized_buffer(
    capacity: int, size: int = 0, batch_size: int = 64
) -> TensorDictReplayBuffer:
    """A prioritized buffer holding ``size`` transitions, each its own slot number."""
    buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(capacity),
        sampler=PrioritizedSampler(capacity, ALPHA, BETA),
        batch_size=batch_size,
    )
    if size:
        buffer.extend(TensorDict(slot=torch.arange(size), batch_size=[size]))
    return buffer


def test_draws_follow_the_priorities_and_carry_their_importance_weights():
    # three blocks and a part of a fourth, slot i with TD error i % 4 (0 gives only eps)
    size = 3 * BLOCK + 17
    buffer = prioritized_buffer(4 * BLOCK, size, batch_size=200_000)
    slots = torch.arange(size)
    update_priorities(buffer, TensorDict(index=slots, td_error=(slots % 4).float()))
    torch.manual_seed(0)
    batch = buffer.sample()
    assert torch.equal(batch["slot"], batch["index"])  # the storage's own slots
    assert batch["index"].max() < size  # never an empty slot
    priority = ((slots % 4).double() + 1e-6) ** ALPHA
    drawn = torch.bincount(batch["slot"] % 4, minlength=4).double() / len(batch)
    expected = torch.stack([priority[slots % 4 == k].sum() for k in range(4)]) / priority.sum()
    assert torch.allclose(drawn, expected, atol=0.005)  # 200k draws: sigma about 0.001
    weight = (priority[batch["slot"]] / priority.min()) ** -BETA
    assert torch.allclose(batch["priority_weight"].double(), weight, rtol=1e-6)


def test_a_new_transition_gets_the_largest_priority_so_far():
    buffer = prioritized_buffer(100, 10)
    update_priorities(buffer, TensorDict(index=torch.arange(10), td_error=torch.arange(10.0)))
    buffer.extend(TensorDict(slot=torch.tensor([10]), batch_size=[1]))
    priority = buffer.sampler.priority.view(-1)
    assert priority[10] == priority[:10].max() == (9.0 + 1e-6) ** ALPHA


def test_the_priorities_round_trip_through_a_checkpoint_buffer(tmp_path):
    buffer = prioritized_buffer(4 * BLOCK, 2 * BLOCK + 5)
    for _ in range(5):
        batch = buffer.sample()
        update_priorities(buffer, batch.set("td_error", torch.rand(len(batch))))
    saved = save_buffer(buffer, tmp_path / "buffer")
    restored = prioritized_buffer(4 * BLOCK)
    load_buffer(restored, tmp_path / "buffer", saved)
    assert torch.equal(restored.sampler.priority, buffer.sampler.priority)
    assert restored.sampler.max_priority == buffer.sampler.max_priority
    draws = []
    for each in (buffer, restored):
        torch.manual_seed(1)
        draws.append(each.sample())
    assert torch.equal(draws[0]["index"], draws[1]["index"])
    assert torch.equal(draws[0]["priority_weight"], draws[1]["priority_weight"])


def evaluations(run_dir) -> list[dict]:
    return evaluation_columns(run_dir, "frames", "updates", "return")


def test_a_prioritized_run_resumed_from_its_checkpoint_equals_the_whole_run(tiny_run, tmp_path):
    # the shared tiny run is the whole run: the default config replays with priorities
    assert OmegaConf.load(tiny_run / ".hydra" / "config.yaml").agent.priority_alpha > 0
    part = tmp_path / "part"
    result = run_in_process(
        "migration.train",
        *TINY_TRAINING,
        "train.total_frames=2048",
        "eval.figures=false",  # the rows are compared, not the figures
        f"hydra.run.dir={part}",
    )
    assert result.returncode == 0, result.stderr[-2000:]
    result = run_in_process("migration.train", f"resume={part}", "train.total_frames=3072")
    assert result.returncode == 0, result.stderr[-2000:]
    assert evaluations(part) == evaluations(tiny_run)
    assert len(evaluations(tiny_run)) >= 3
