"""The SAC networks, loss and update: what the TD target bootstraps from, how an update runs."""

import pickle
import warnings
from collections.abc import Callable
from pathlib import Path

import pytest
import torch
from filelock import FileLock
from tensordict import TensorDict
from torch import nn
from torchrl.data import Bounded

from migration.agents import compile_cache
from migration.agents.inductor_backend import (
    _inductor_decompositions,
    _update_decompositions,
    update_backend,
)
from migration.agents.sac import (
    SACConfig,
    learning_rate,
    make_actor,
    make_loss,
    make_optimizers,
    make_qvalue,
    make_update,
)

OBSERVATION_SIZE, BATCH = 7, 32


def transitions(terminated: bool, truncated: bool) -> TensorDict:
    """A replay batch whose every transition ends its episode as asked."""
    generator = torch.Generator().manual_seed(0)

    def flag(value: bool) -> torch.Tensor:
        return torch.full((BATCH, 1), value)

    return TensorDict(
        observation=torch.randn(BATCH, OBSERVATION_SIZE, generator=generator),
        action=torch.rand(BATCH, 2, generator=generator) * 2 - 1,
        next=TensorDict(
            observation=torch.randn(BATCH, OBSERVATION_SIZE, generator=generator),
            reward=torch.full((BATCH, 1), -5.0),
            done=flag(terminated or truncated),
            terminated=flag(terminated),
            truncated=flag(truncated),
            batch_size=[BATCH],
        ),
        batch_size=[BATCH],
    )


def networks(cfg: SACConfig) -> tuple:
    """The actor and the Q network of ``cfg``, for the test transitions."""
    actor = make_actor(
        OBSERVATION_SIZE,
        Bounded(-1.0, 1.0, shape=(2,)),
        cfg.hidden_sizes,
        cfg.activation,
    )
    qvalue = make_qvalue(OBSERVATION_SIZE, 2, cfg.hidden_sizes, cfg.activation)
    return actor, qvalue


def critic_loss(timeout_is_terminal: bool, batch: TensorDict) -> float:
    torch.manual_seed(0)  # same networks, same sampled next actions
    cfg = SACConfig(hidden_sizes=[16], timeout_is_terminal=timeout_is_terminal)
    loss, _ = make_loss(*networks(cfg), cfg)
    return loss(batch)["loss_qvalue"].item()


@pytest.mark.parametrize("timeout_is_terminal", [True, False])
def test_a_timeout_ends_the_td_target_only_when_asked(timeout_is_terminal):
    timed_out = critic_loss(timeout_is_terminal, transitions(terminated=False, truncated=True))
    ended = critic_loss(timeout_is_terminal, transitions(terminated=True, truncated=False))
    running = critic_loss(timeout_is_terminal, transitions(terminated=False, truncated=False))
    assert ended != pytest.approx(running)  # the bootstrap term is not negligible here
    if timeout_is_terminal:
        assert timed_out == pytest.approx(ended)
    else:
        assert timed_out == pytest.approx(running)


def test_learning_rate_is_constant_or_falls_along_a_cosine_to_its_final_value():
    assert learning_rate(1e-3, None, 0.7) == 1e-3
    assert learning_rate(1e-3, 1e-4, 0.0) == pytest.approx(1e-3)
    assert learning_rate(1e-3, 1e-4, 0.5) == pytest.approx(5.5e-4)
    assert learning_rate(1e-3, 1e-4, 1.0) == pytest.approx(1e-4)
    assert learning_rate(1e-3, 1e-4, 1.3) == pytest.approx(1e-4)  # resumed past the end


@pytest.mark.parametrize("activation, module", [("relu", nn.ReLU), ("silu", nn.SiLU)])
def test_the_networks_use_the_activation_asked_for(activation, module):
    for network in networks(SACConfig(hidden_sizes=[16, 16], activation=activation)):
        nonlinear = [m for m in network.modules() if isinstance(m, (nn.ReLU, nn.SiLU, nn.ELU))]
        assert len(nonlinear) == 2 and all(type(m) is module for m in nonlinear)


def trained_parameters(fused: bool, updates: int = 3) -> torch.Tensor:
    """All parameters of the loss (actor, critics, targets, alpha), flat, after a few updates
    from the same seed."""
    torch.manual_seed(0)
    cfg = SACConfig(hidden_sizes=[16], fused_adam=fused)
    loss, _ = make_loss(*networks(cfg), cfg)
    update = make_update(loss, make_optimizers(loss, cfg.lr, fused=cfg.fused_adam), cfg)
    for _ in range(updates):
        losses = update(transitions(terminated=False, truncated=False))
        assert set(losses.keys()) == {"loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy"}
    return torch.cat([p.detach().flatten() for p in loss.parameters()])


def test_an_update_is_deterministic_for_a_seed_and_fused_adam_computes_the_same_step():
    plain, fused = trained_parameters(fused=False), trained_parameters(fused=True)
    assert torch.equal(plain, trained_parameters(fused=False))
    assert torch.equal(fused, trained_parameters(fused=True))
    assert torch.allclose(plain, fused, rtol=1e-5, atol=1e-6)
    assert not torch.equal(plain, trained_parameters(fused=False, updates=0))  # they moved


def test_one_adam_over_all_parameters_steps_as_one_adam_each_one_parameter_at_a_time():
    """The default, one foreach Adam over every SAC parameter, against torch's default on the
    CPU (one parameter at a time) and against an Adam each for the actor, the critics and
    alpha (the default before; checkpoints of it resume as the one Adam: tests/test_checkpoint)."""

    def trained(way: str) -> torch.Tensor:
        torch.manual_seed(0)
        cfg = SACConfig(hidden_sizes=[16])
        loss, _ = make_loss(*networks(cfg), cfg)
        optimizers = make_optimizers(loss, cfg.lr)
        if way == "one parameter at a time":
            optimizers["sac"].param_groups[0]["foreach"] = None
        if way == "an Adam each":
            optimizers = {
                "actor": torch.optim.Adam(loss.actor_network_params.values(True, True), cfg.lr),
                "qvalue": torch.optim.Adam(loss.qvalue_network_params.values(True, True), cfg.lr),
                "alpha": torch.optim.Adam([loss.log_alpha], cfg.lr),
            }
        update = make_update(loss, optimizers, cfg)
        for _ in range(5):
            update(transitions(terminated=False, truncated=False))
        return torch.cat([p.detach().flatten() for p in loss.parameters()])

    (optimizer,) = make_optimizers(loss_and_batch()[0], 1e-3).values()
    assert optimizer.param_groups[0]["foreach"]
    default = trained("default")
    assert torch.equal(default, trained("one parameter at a time"))
    assert torch.equal(default, trained("an Adam each"))


def first_update(activation: str, compile: bool, keep_update: list | None = None):
    """The losses, gradients ``[P]`` and TD errors ``[B]`` of one update from the same seed
    (the update itself appended to ``keep_update`` where one is given)."""
    torch.manual_seed(0)
    cfg = SACConfig(hidden_sizes=[16], fused_adam=True, activation=activation, compile=compile)
    loss, _ = make_loss(*networks(cfg), cfg)
    update = make_update(loss, make_optimizers(loss, cfg.lr, fused=True), cfg)
    batch = transitions(terminated=False, truncated=False)
    losses = torch.stack(list(update(batch).values()))
    if keep_update is not None:
        keep_update.append(update)
    # the update leaves its gradients in .grad (the next one clears them)
    grads = torch.cat([p.grad.flatten() for p in loss.parameters() if p.grad is not None])
    return losses, grads, batch["td_error"]  # written into the batch, for prioritized replay


@pytest.fixture
def traced(shared_folder) -> Callable[[str], tuple[tuple, str, bytes]]:
    """``traced(activation)``: the results of :func:`first_update` compiled into an empty cache,
    and the name and content of the compile it saved there. Traced once in the suite (a compile
    costs seconds): a worker that asks later loads what the first saved, as a later training
    on the machine does."""

    def trace(activation: str) -> tuple[tuple, str, bytes]:
        folder = shared_folder / f"traced-{activation}"
        with FileLock(shared_folder / f"traced-{activation}.lock"):
            if not (folder / "results.pt").exists():
                with pytest.MonkeyPatch.context() as monkeypatch:
                    monkeypatch.setenv("MIGRATION_COMPILE_CACHE", str(folder / "cache"))
                    results = first_update(activation, compile=True)
                torch.save(results, folder / "results.pt")
        (saved,) = (folder / "cache").glob("*.bin")
        return torch.load(folder / "results.pt"), saved.name, saved.read_bytes()

    return trace


def cache_holding(monkeypatch, folder: Path, traced: Callable, activation: str) -> Path:
    """Point the compile cache at ``folder``, holding the compile :func:`traced` saved for
    ``activation``'s networks under the ReLU networks' key. Returns that file."""
    relu_file = folder / traced("relu")[1]
    folder.mkdir()
    relu_file.write_bytes(traced(activation)[2])
    monkeypatch.setenv("MIGRATION_COMPILE_CACHE", str(folder))
    return relu_file


def no_trace(*args, **kwargs):
    raise AssertionError("traced again")


def test_the_compiled_relu_backward_reads_the_saved_output_as_eager_autograd_does(
    tmp_path, monkeypatch, traced
):
    """No bool mask ``output <= 0`` kept for the backward (slow to store, compiled, on the
    CPU): the backward runs eager autograd's kernel on the float output."""
    cache_holding(monkeypatch, tmp_path / "cache", traced, "relu")
    monkeypatch.setattr(compile_cache.torch, "compile", no_trace)
    updates = []
    first_update("relu", compile=True, keep_update=updates)
    with torch.profiler.profile() as profile:
        updates[0](transitions(terminated=False, truncated=False))
    operators = {event.key for event in profile.key_averages()}
    assert "aten::threshold_backward" in operators


def test_the_compiled_updates_decompositions_pickle_for_inductors_graph_cache():
    table = _update_decompositions()
    assert torch.ops.aten.threshold_backward.default not in table
    assert len(table) > 100  # the rest of Inductor's table
    assert pickle.loads(pickle.dumps(table)) == table
    # the cache key names the operators decomposed: Inductor's whole table keys other code
    assert pickle.dumps(_inductor_decompositions()) != pickle.dumps(table)


def loss_and_batch(seed: int = 0, **config) -> tuple:
    torch.manual_seed(seed)
    cfg = SACConfig(**{"hidden_sizes": [16], **config})
    return make_loss(*networks(cfg), cfg)[0], transitions(terminated=False, truncated=False)


def test_a_checkpoints_state_dict_leaves_the_loss_under_the_same_compile_cache_key():
    """SACLoss registers its target entropy lazily (its first loss, or the first checkpoint's
    state_dict): a loss that changed under a checkpoint would key another compile, and a resumed
    run would compile its update anew (seconds of every resume)."""
    loss, batch = loss_and_batch()
    before = compile_cache.cache_key(make_update, loss, batch, update_backend)
    loss.state_dict()
    assert compile_cache.cache_key(make_update, loss, batch, update_backend) == before


@pytest.mark.parametrize("activation", ["relu", "silu"])
def test_the_compiled_update_computes_the_eager_losses_and_gradients(activation, traced):
    (eager_losses, eager_grads, eager_td_error) = first_update(activation, compile=False)
    (losses, grads, td_error), _, _ = traced(activation)
    # the same random draws (from torch's generator) and parameters: equal up to float rounding
    assert torch.allclose(eager_losses, losses, rtol=1e-5, atol=1e-7)
    assert torch.allclose(eager_grads, grads, rtol=1e-4, atol=1e-6)
    assert grads.abs().max() > 1e-3
    assert td_error.shape == (BATCH,) and torch.allclose(eager_td_error, td_error, rtol=1e-5)


def test_a_compiled_update_is_loaded_from_the_cache_and_computes_what_its_trace_computed(
    tmp_path, monkeypatch, traced
):
    cache_holding(monkeypatch, tmp_path / "cache", traced, "relu")
    monkeypatch.setattr(compile_cache.torch, "compile", no_trace)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a cached compile it could not use would warn
        loaded = first_update("relu", compile=True)
    for got, expected in zip(loaded, traced("relu")[0], strict=True):  # losses, grads, TD errors
        assert torch.equal(got, expected)


def test_the_cache_key_names_the_modules_structure_not_its_parameters_values():
    def key(seed: int = 0, **config) -> str:
        loss, batch = loss_and_batch(seed, **config)
        return compile_cache.cache_key(make_update, loss, batch, update_backend)

    assert key(seed=0) == key(seed=1)
    others = [
        key(activation="silu"),
        key(hidden_sizes=[32]),
        key(hidden_sizes=[16, 16]),
        key(loss_function="smooth_l1"),
    ]
    assert len({key(), *others}) == 5


@pytest.mark.parametrize(
    "saved, reason",
    [
        ("bytes", ".*"),  # unreadable
        ("silu", "computes other values than the eager function"),  # the check against eager
    ],
)
def test_a_cached_compile_that_does_not_fit_is_compiled_anew_with_a_warning(
    tmp_path, monkeypatch, traced, saved, reason
):
    """What lies under the ReLU networks' key is not their compile: bytes that are not a
    compiled function, or the SiLU networks' compile."""
    relu_file = cache_holding(monkeypatch, tmp_path / "cache", traced, "silu")
    if saved == "bytes":
        relu_file.write_bytes(b"not a compiled function")
    stale = relu_file.read_bytes()
    with pytest.warns(UserWarning, match=f"is not usable \\({reason}\\); compiling anew"):
        again = first_update("relu", compile=True)
    for got, expected in zip(again, traced("relu")[0], strict=True):
        assert torch.allclose(got, expected, rtol=1e-5, atol=1e-7)
    assert relu_file.read_bytes() != stale  # the fitting compile, written over it


def test_critic_layer_norm_normalises_each_hidden_layer_of_the_critics_alone():
    torch.manual_seed(0)
    cfg = SACConfig(hidden_sizes=[32, 16], critic_layer_norm=True)
    qvalue = make_qvalue(OBSERVATION_SIZE, 2, cfg.hidden_sizes, layer_norm=cfg.critic_layer_norm)
    norms = [m for m in qvalue.modules() if isinstance(m, nn.LayerNorm)]
    assert [m.normalized_shape for m in norms] == [(32,), (16,)]
    seen = []
    for norm in norms:
        norm.register_forward_hook(lambda module, args, out: seen.append(out))
    batch = transitions(terminated=False, truncated=False)
    assert qvalue(batch)["state_action_value"].shape == (BATCH, 1)
    for out in seen:  # [BATCH, width]: zero mean, unit variance over each row's features
        assert out.mean(-1).abs().max() < 1e-5
        assert out.var(-1, unbiased=False).sub(1).abs().max() < 1e-3
    plain = make_qvalue(OBSERVATION_SIZE, 2, cfg.hidden_sizes)
    assert not any(isinstance(m, nn.LayerNorm) for m in plain.modules())
