"""Proportional prioritized replay (Schaul et al. 2016, Sec. 3.3-3.4) as a TorchRL sampler.

A transition ``i`` is drawn with probability ``P(i) = p_i / sum_k p_k`` where ``p_i =
(|delta_i| + eps) ** alpha`` and ``delta_i`` is its last TD error; a new transition gets the
largest priority so far, so that it is drawn at least once soon. The loss weighs each drawn
transition by ``w_i = (p_i / min_k p_k) ** -beta`` (the paper's ``(N P(i)) ** -beta`` over its
maximum), which SACLoss reads from the batch's ``priority_weight``.

TorchRL's own ``PrioritizedSampler`` keeps its sum tree in a C++ extension that does not load
against torch 2.13 (an undefined symbol at import), so this one is plain torch, its priorities
on the CPU whatever the storage's device. They live in blocks of :data:`BLOCK` slots with a sum
per block, and a draw picks a block by its sum, then a slot inside it, in two ``searchsorted``
over short prefix sums.
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.data import TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import Sampler
from torchrl.data.replay_buffers.storages import Storage

BLOCK = 128  # slots per block of priorities


class PrioritizedSampler(Sampler):
    """Draws slots of a storage of ``capacity`` transitions in proportion to their priority.

    Random numbers come from torch's global generator (as TorchRL's uniform sampler's), so a
    seed decides the draws and a checkpoint's RNG state resumes them.
    """

    def __init__(self, capacity: int, alpha: float, beta: float, eps: float = 1e-6):
        blocks = -(-capacity // BLOCK)
        self.alpha, self.beta, self.eps = alpha, beta, eps
        self.priority = torch.zeros(blocks, BLOCK, dtype=torch.float64)  # p_i, 0 where empty
        self.block_sum = torch.zeros(blocks, dtype=torch.float64)  # sum of each block's p_i
        self.block_min = torch.full((blocks,), torch.inf, dtype=torch.float64)  # of stored p_i
        self.max_priority = 1.0  # of any transition so far: a new one's priority

    # ---------------------------------------------------------------- writing
    def extend(self, index: torch.Tensor) -> None:
        self._set(torch.as_tensor(index).reshape(-1), self.max_priority)

    def add(self, index: int) -> None:
        self.extend(torch.tensor([index]))

    def update_priority(
        self, index: torch.Tensor, priority: torch.Tensor, *, storage: Storage | None = None
    ) -> None:
        """Set the priorities of slots ``index`` ``[B]`` from their TD errors ``priority``
        ``[B]`` (any sign): ``p = (|delta| + eps) ** alpha``."""
        value = (priority.detach().reshape(-1).abs().double().cpu() + self.eps) ** self.alpha
        self.max_priority = max(self.max_priority, float(value.max()))
        self._set(index.reshape(-1).cpu(), value)

    def _set(self, index: torch.Tensor, value: torch.Tensor | float) -> None:
        flat = self.priority.view(-1)
        flat[index] = value
        blocks = torch.unique(index // BLOCK)
        self._summarise(blocks)

    def _summarise(self, blocks: torch.Tensor) -> None:
        """Recompute the sums and minima of ``blocks`` from their priorities."""
        priority = self.priority[blocks]  # [b, BLOCK]
        self.block_sum[blocks] = priority.sum(-1)
        self.block_min[blocks] = priority.where(priority > 0, torch.inf).amin(-1)

    # ---------------------------------------------------------------- drawing
    def sample(self, storage: Storage, batch_size: int) -> tuple[torch.Tensor, dict[str, Any]]:
        """``batch_size`` slots drawn with replacement, and their importance weights."""
        if len(storage) == 0:
            raise RuntimeError("cannot sample from an empty replay buffer")
        cumulative = self.block_sum.cumsum(0)  # [blocks]
        mass = torch.rand(batch_size, dtype=torch.float64) * cumulative[-1]  # [B]
        block = torch.searchsorted(cumulative, mass, right=True).clamp_max_(len(cumulative) - 1)
        mass = mass - (cumulative[block] - self.block_sum[block])  # the mass left in the block
        inside = self.priority[block].cumsum(-1)  # [B, BLOCK]
        slot = torch.searchsorted(inside, mass.unsqueeze(-1), right=True).squeeze(-1)
        index = (block * BLOCK + slot.clamp_max_(BLOCK - 1)).clamp_max_(len(storage) - 1)
        weight = (self.priority.view(-1)[index] / self.block_min.min()) ** -self.beta
        device = getattr(storage, "device", "cpu")
        return index.to(device), {"priority_weight": weight.float().to(device)}

    # ---------------------------------------------------------------- state
    def state_dict(self) -> dict[str, Any]:
        """The priorities of the stored slots (a prefix of the storage, which TorchRL's writer
        fills from slot 0) and the largest priority so far."""
        flat = self.priority.view(-1)
        stored = int((flat > 0).sum())
        return {"priority": flat[:stored].clone(), "max_priority": self.max_priority}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        if not state_dict:  # a uniform buffer's: keep the priorities its transitions came with
            return
        self._empty()
        saved = state_dict["priority"]
        self.priority.view(-1)[: len(saved)] = saved
        self._summarise(torch.arange(len(self.block_sum)))
        self.max_priority = float(state_dict["max_priority"])

    def _empty(self) -> None:
        self.priority.zero_()
        self.block_sum.zero_()
        self.block_min.fill_(torch.inf)
        self.max_priority = 1.0

    def dumps(self, path) -> None:  # the checkpoint saves state_dict() instead
        raise NotImplementedError("save PrioritizedSampler.state_dict() with the checkpoint")

    def loads(self, path) -> None:
        raise NotImplementedError("load PrioritizedSampler.state_dict() from the checkpoint")


def update_priorities(buffer: TensorDictReplayBuffer, batch: TensorDictBase) -> None:
    """Give the transitions of a sampled ``batch`` their new TD errors (``td_error``, which
    SACLoss writes into the batch) as priorities; nothing for uniform replay."""
    if isinstance(buffer.sampler, PrioritizedSampler):
        buffer.sampler.update_priority(batch["index"], batch["td_error"])
