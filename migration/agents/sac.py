"""Soft Actor-Critic from TorchRL's parts: a tanh-Gaussian actor, twin Q networks, SACLoss."""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.data import TensorSpec
from torchrl.envs.utils import ExplorationType
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.modules.distributions.utils import safetanh_noeps
from torchrl.objectives import SACLoss, SoftUpdate

from migration.agents.compile_cache import compile_batch_function
from migration.agents.inductor_backend import update_backend
from migration.checks import require

# The hidden layers' nonlinearity by name (SACConfig.activation).
ACTIVATIONS: dict[str, type[nn.Module]] = {"relu": nn.ReLU, "silu": nn.SiLU, "elu": nn.ELU}


MAX_BATCH_SIZE = 1_000_000  # transitions of one gradient update
# 2 log 2: the entropy of the uniform distribution on the action box [-1, 1]^2, above any that a
# tanh-squashed Gaussian policy reaches: a target beyond it grows the entropy coefficient alpha
# without bound
MAX_TARGET_ENTROPY = 2 * math.log(2)


@dataclass
class SACConfig:
    """Soft Actor-Critic (Haarnoja et al. 2018) through TorchRL's SACLoss."""

    name: str = "sac"
    hidden_sizes: list[int] = field(default_factory=lambda: [256, 256])  # MLP, actor and Q
    # The hidden layers' nonlinearity (ACTIVATIONS).
    activation: str = "relu"
    lr: float = 3e-4  # Adam, actor, critics and alpha
    lr_final: float | None = None  # if set, lr falls to this along a cosine over train.total_frames
    gamma: float = 0.99
    tau: float = 0.005  # soft target update rate
    batch_size: int = 256
    buffer_size: int = 1_000_000
    alpha_init: float = 1.0
    max_alpha: float | None = None  # cap on the automatically tuned entropy coefficient
    target_entropy: float = -2.0  # -(action dim)
    loss_function: str = "l2"  # critic loss: l2 or smooth_l1
    updates_per_frame: float = 1.0  # gradient updates per environment frame (agent step)
    n_steps: int = 1  # n-step TD targets (TorchRL's MultiStep); 1 is plain SAC
    # Prioritized replay (migration.agents.replay, Schaul et al. 2016): transitions drawn in
    # proportion to |TD error| ** priority_alpha (0: uniformly), the loss weighed by importance
    # weights of exponent priority_beta.
    priority_alpha: float = 0.0
    priority_beta: float = 0.4
    # The TD target stops at a timeout as at any other end: time is in the observation, so
    # t = t_max is a terminal state of the task (Pardo et al. 2018), not a cut-off to bootstrap.
    timeout_is_terminal: bool = True
    # How an update runs (none changes what it computes beyond float rounding; each is
    # deterministic for a seed on the CPU). Measured by `python -m migration.bench sac`.
    # Adam's fused kernel, one pass over each parameter per step. Off by default: its rounding
    # differs from plain Adam's, so a run takes another path, and with it the default config
    # met the bar later (docs/benchmarks.md).
    fused_adam: bool = False
    # torch.compile the loss and its backward: faster updates after a compile kept on disk
    # (docs/benchmarks.md). A compiled training takes another path than the eager one (other
    # rounding, and another with each train.threads). conf/agent/sac.yaml turns it on: with
    # prioritized replay and an evaluation every batch it met the bar on all five seeds with
    # fewer updates at the median than the eager update (docs/benchmarks.md); agent=sac_paper
    # stays eager.
    compile: bool = False
    # LayerNorm after each hidden Linear of the critics (before the activation; Ball et al.
    # 2023 use it to keep Q from diverging at large learning rates); the actor has none.
    critic_layer_norm: bool = False

    def check(self, prefix: str = "agent") -> None:
        require(
            self.activation in ACTIVATIONS,
            f"{prefix}.activation",
            self.activation,
            " or ".join(ACTIVATIONS),
        )
        sizes = list(self.hidden_sizes)
        require(
            len(sizes) >= 1 and all(1 <= h <= 4096 for h in sizes),
            f"{prefix}.hidden_sizes",
            sizes,
            "one or more layer widths in 1..4096",
        )
        require(0 < self.lr < 1, f"{prefix}.lr", self.lr, "0 < lr < 1")
        require(
            self.lr_final is None or 0 < self.lr_final <= self.lr,
            f"{prefix}.lr_final",
            self.lr_final,
            f"null or 0 < lr_final <= lr={self.lr}",
        )
        require(0 < self.gamma < 1, f"{prefix}.gamma", self.gamma, "0 < gamma < 1")
        require(0 < self.tau <= 1, f"{prefix}.tau", self.tau, "0 < tau <= 1")
        require(
            1 <= self.batch_size <= MAX_BATCH_SIZE,
            f"{prefix}.batch_size",
            self.batch_size,
            f"1..{MAX_BATCH_SIZE:.0e}",
        )
        require(
            self.buffer_size >= self.batch_size,
            f"{prefix}.buffer_size",
            self.buffer_size,
            f">= batch_size={self.batch_size}",
        )
        require(self.alpha_init > 0, f"{prefix}.alpha_init", self.alpha_init, "> 0")
        require(
            self.max_alpha is None or self.max_alpha >= self.alpha_init,
            f"{prefix}.max_alpha",
            self.max_alpha,
            f"null or >= alpha_init={self.alpha_init}",
        )
        require(
            self.target_entropy < MAX_TARGET_ENTROPY,
            f"{prefix}.target_entropy",
            self.target_entropy,
            f"< 2 log 2 = {MAX_TARGET_ENTROPY:.4g}, the entropy of the uniform distribution on the "
            "action box [-1, 1]^2, above any the policy reaches",
        )
        require(
            self.loss_function in ("l2", "smooth_l1"),
            f"{prefix}.loss_function",
            self.loss_function,
            "l2 or smooth_l1",
        )
        require(
            0 < self.updates_per_frame <= 64,
            f"{prefix}.updates_per_frame",
            self.updates_per_frame,
            "0 < updates_per_frame <= 64",
        )
        require(1 <= self.n_steps <= 100, f"{prefix}.n_steps", self.n_steps, "1..100")
        for name in ("priority_alpha", "priority_beta"):
            value = getattr(self, name)
            require(0 <= value <= 1, f"{prefix}.{name}", value, "0 <= exponent <= 1")


def make_actor(
    observation_size: int,
    action_spec: TensorSpec,
    hidden_sizes: list[int],
    activation: str = "relu",
):
    """Policy ``observation [N, D] -> action [N, A]`` in [-1, 1] through a tanh-Gaussian.

    ``action_spec`` is the unbatched spec of one agent's action, shape ``[A]``, bounds [-1, 1].
    """
    action_size = action_spec.shape[-1]
    net = nn.Sequential(
        _mlp(observation_size, 2 * action_size, hidden_sizes, activation),
        NormalParamExtractor(scale_mapping="biased_softplus_1.0", scale_lb=1e-4),
    )
    module = TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"])
    return ProbabilisticActor(
        module,
        in_keys=["loc", "scale"],
        spec=action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -1.0, "high": 1.0},  # SnapshotPolicy's action assumes these
        default_interaction_type=ExplorationType.RANDOM,
        return_log_prob=False,
    )


def policy_network(actor) -> nn.Sequential:
    """The network of a :func:`make_actor` policy: ``observation -> (loc, scale)``."""
    return actor.module[0].module


def policy_snapshot(actor) -> TensorDictBase:
    """A copy of the policy network's parameters as they are now (for :class:`SnapshotPolicy`;
    ``snapshot.to_module(policy_network(actor))`` puts them back for a while)."""
    return TensorDict.from_module(policy_network(actor)).data.clone()


class SnapshotPolicy(nn.Module):
    """The deterministic policies of S parameter snapshots of one actor, as one batched op.

    Called on the tensordict of an environment of S x E agents, snapshot s acts for agents
    ``s*E .. (s+1)*E - 1``: each Linear layer of the policy network is one ``baddbmm`` over the
    stacked weights ``[S, out, in]`` and every other layer (the activations, the split into loc
    and scale) runs as it is. The action is the deterministic one of the actor's TanhNormal on
    [-1, 1] (``TanhNormal.deterministic_sample``: its safe tanh of the Normal's mean, ``loc``),
    computed without building the distribution (a cost at every evaluation step); the same to
    the bit (tests/test_snapshots.py). A snapshot's actions do not depend on S, to the
    bit, where they may differ from the actor's own ``nn.Linear`` in the last bit: so every
    evaluation of a trained actor runs through this module, S = 1 alone included
    (:func:`migration.evaluate.evaluate_actor`).
    """

    def __init__(self, actor, snapshots: list[TensorDictBase]):
        super().__init__()
        self.network = policy_network(actor)
        self.stacked = torch.stack(snapshots)  # [S] of the network's parameters

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        snapshots = self.stacked.shape[0]
        x = tensordict["observation"].unflatten(0, (snapshots, -1))  # [S, E, D]
        loc, _ = self._batched(self.network, self.stacked, x)  # [S, E, A]
        return tensordict.set("action", safetanh_noeps(loc.flatten(0, 1)))

    def _batched(self, module: nn.Module, params: TensorDictBase | None, x):
        if isinstance(module, nn.Sequential):
            for name, layer in module.named_children():
                x = self._batched(layer, params.get(name, None), x)
            return x
        if isinstance(module, nn.Linear):  # x [S, E, in] @ weight [S, out, in]^T + bias [S, out]
            return torch.baddbmm(params["bias"][:, None, :], x, params["weight"].transpose(1, 2))
        return module(x)  # acts on the last dimension alone, whatever the leading ones


def make_qvalue(
    observation_size: int,
    action_size: int,
    hidden_sizes: list[int],
    activation: str = "relu",
    layer_norm: bool = False,
):
    """Critic ``(observation [N, D], action [N, A]) -> state_action_value [N, 1]``, with a
    LayerNorm after each hidden Linear if ``layer_norm``."""
    net = _mlp(observation_size + action_size, 1, hidden_sizes, activation, layer_norm)
    return ValueOperator(net, in_keys=["action", "observation"])


def _mlp(
    in_features: int,
    out_features: int,
    hidden_sizes: list[int],
    activation: str,
    layer_norm: bool = False,
) -> MLP:
    """The actor's and the critics' network: ``hidden_sizes`` layers of ``activation``, each
    after a LayerNorm of its Linear's output if ``layer_norm``."""
    norm = (
        {"norm_class": nn.LayerNorm, "norm_kwargs": [{"normalized_shape": h} for h in hidden_sizes]}
        if layer_norm
        else {}
    )
    return MLP(
        in_features=in_features,
        out_features=out_features,
        num_cells=list(hidden_sizes),
        activation_class=ACTIVATIONS[activation],
        **norm,
    )


def make_loss(actor, qvalue, cfg: Any) -> tuple[SACLoss, SoftUpdate]:
    """SACLoss with two Q networks and automatic entropy tuning, and its target updater."""
    loss = SACLoss(
        actor_network=actor,
        qvalue_network=qvalue,
        num_qvalue_nets=2,
        loss_function=cfg.loss_function,
        alpha_init=cfg.alpha_init,
        max_alpha=cfg.max_alpha,
        target_entropy=cfg.target_entropy,
        delay_qvalue=True,
    )
    if cfg.timeout_is_terminal:
        # the TD target reads "done" (arrived, left or timed out) instead of "terminated"
        loss.set_keys(terminated="done")
    loss.make_value_estimator(gamma=cfg.gamma)
    # SACLoss registers its target entropy as a buffer the first time it is read (its first
    # loss, or the first checkpoint's state_dict): read now, the module is the same from the
    # first update on, and a compiled update is traced once instead of again at the first
    # checkpoint; the values and the state_dict are the same either way
    _ = loss.target_entropy
    return loss, SoftUpdate(loss, tau=cfg.tau)


def make_optimizers(
    loss: SACLoss, lr: float, fused: bool = False
) -> dict[str, torch.optim.Optimizer]:
    """One Adam over the actor's, the critics' and the entropy coefficient's parameters, in
    that order, by its name in checkpoints (``"sac"``).

    Adam's step acts on each parameter alone, so one Adam over all of them computes the steps
    of one Adam each to the bit (tests/test_sac.py), in one call: one fixed cost of a step
    instead of three (which dominates the step of the one-element ``log_alpha``).
    ``fused`` (``SACConfig.fused_adam``) selects Adam's fused kernel, one pass over each
    parameter, instead of a kernel per operation. Those run over all parameters at once
    (``foreach``: the same step to the bit as one parameter at a time, torch's default on the
    CPU, and faster over the default's thirteen tensors).
    """
    parameters = [
        *loss.actor_network_params.flatten_keys().values(),
        *loss.qvalue_network_params.flatten_keys().values(),
        loss.log_alpha,
    ]
    return {"sac": torch.optim.Adam(parameters, lr=lr, fused=fused, foreach=not fused)}


def learning_rate(lr: float, lr_final: float | None, progress: float) -> float:
    """``lr`` at ``progress`` in [0, 1] of training: constant, or a cosine from lr to lr_final."""
    if lr_final is None:
        return lr
    return lr_final + 0.5 * (lr - lr_final) * (1 + math.cos(math.pi * min(max(progress, 0.0), 1.0)))


def set_learning_rate(optimizers: dict[str, torch.optim.Optimizer], lr: float) -> None:
    for optimizer in optimizers.values():
        for group in optimizer.param_groups:
            group["lr"] = lr


LOGGED_KEYS = ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy")


def sac_update(
    loss: SACLoss, optimizers: dict[str, torch.optim.Optimizer], batch: TensorDictBase
) -> TensorDictBase:
    """One gradient step of actor, critics and alpha on a replay batch; returns the losses."""
    for optimizer in optimizers.values():
        optimizer.zero_grad(set_to_none=True)
    out = loss(batch)
    (out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]).backward()
    for optimizer in optimizers.values():
        optimizer.step()
    return out.select(*LOGGED_KEYS).detach()


def make_update(
    loss: SACLoss, optimizers: dict[str, torch.optim.Optimizer], cfg: Any
) -> Callable[[TensorDictBase], TensorDictBase]:
    """``update(batch)``: :func:`sac_update` on a replay batch, compiled if ``cfg.compile``.

    Returns the detached losses, ``alpha`` and ``entropy`` (scalars). The target networks are
    not moved: the caller steps its ``SoftUpdate`` after each update. With ``cfg.compile`` the
    loss and its backward run as ``torch.compile``d graphs (compiled on the first call, or
    loaded from an earlier compile: :mod:`migration.agents.compile_cache`); the optimiser steps
    stay eager (compiled, Adam's steps round differently and were no faster:
    docs/benchmarks.md).
    """
    if not cfg.compile:
        return functools.partial(sac_update, loss, optimizers)
    total_loss = _compiled_total_loss(loss)

    def update(batch: TensorDictBase) -> TensorDictBase:
        for optimizer in optimizers.values():
            optimizer.zero_grad(set_to_none=True)
        total, logged = total_loss(batch)
        total.backward()  # Dynamo cannot trace backward(); AOTAutograd compiled its graph
        for optimizer in optimizers.values():
            optimizer.step()
        return logged

    return update


def _compiled_total_loss(loss: SACLoss) -> Callable[[TensorDictBase], tuple]:
    """``batch -> (total loss, logged values)`` compiled by :func:`update_backend`, traced once
    per machine and then loaded from disk (:mod:`migration.agents.compile_cache`).

    Unlike the eager update's, the compiled update's rounding depends on the thread count
    (2x256 parameters 8e-5 apart after 30 updates on one and on two threads, eager ones equal),
    so a compiled training takes another path with each ``train.threads``.
    """

    def total_loss(batch: TensorDictBase) -> tuple[torch.Tensor, TensorDictBase]:
        out = loss(batch)
        total = out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]
        return total, out.select(*LOGGED_KEYS).detach()

    return compile_batch_function(total_loss, loss, update_backend, name="loss")
