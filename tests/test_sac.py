"""The SAC networks, loss and update: what the TD target bootstraps from, how an update runs."""

import os
import pickle
import subprocess
import sys
import warnings
from pathlib import Path

import pytest
import torch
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


def first_update(activation: str, compile: bool):
    """The losses, gradients ``[P]`` and TD errors ``[B]`` of one update from the same seed."""
    torch.manual_seed(0)
    cfg = SACConfig(hidden_sizes=[16], fused_adam=True, activation=activation, compile=compile)
    loss, _ = make_loss(*networks(cfg), cfg)
    update = make_update(loss, make_optimizers(loss, cfg.lr, fused=True), cfg)
    batch = transitions(terminated=False, truncated=False)
    losses = torch.stack(list(update(batch).values()))
    # the update leaves its gradients in .grad (the next one clears them)
    grads = torch.cat([p.grad.flatten() for p in loss.parameters() if p.grad is not None])
    return losses, grads, batch["td_error"]  # written into the batch, for prioritized replay


def compiled_update() -> tuple:
    """A compiled update of a small agent, called once (so compiled), and its loss."""
    torch.manual_seed(0)
    cfg = SACConfig(hidden_sizes=[16], compile=True)
    loss, _ = make_loss(*networks(cfg), cfg)
    update = make_update(loss, make_optimizers(loss, cfg.lr), cfg)
    update(transitions(terminated=False, truncated=False))
    return loss, update


def test_the_compiled_relu_backward_reads_the_saved_output_as_eager_autograd_does():
    """No bool mask ``output <= 0`` kept for the backward (slow to store, compiled, on the
    CPU): the backward runs eager autograd's kernel on the float output."""
    _, update = compiled_update()
    with torch.profiler.profile() as profile:
        update(transitions(terminated=False, truncated=False))
    operators = {event.key for event in profile.key_averages()}
    assert "aten::threshold_backward" in operators


def test_the_compiled_update_compiles_where_the_environment_variable_ci_is_set(tmp_path):
    """Wherever ``CI`` is set (GitHub Actions sets it), Inductor runs a check meant for torch's
    own CI on the fallbacks it makes: ReLU's backward, kept undecomposed, must not meet it. A
    fresh process and empty caches, so that Inductor lowers the graph."""
    env = {
        **os.environ,
        "CI": "true",
        "TORCHINDUCTOR_CACHE_DIR": str(tmp_path / "inductor"),
        "MIGRATION_COMPILE_CACHE": str(tmp_path / "migration"),
    }
    script = "from tests.test_sac import first_update; first_update('relu', compile=True)"
    run = subprocess.run(
        [sys.executable, "-c", script],
        env=env,
        cwd=Path(__file__).parents[1],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 0, run.stderr[-2000:]
    assert "compiled without a cache" not in run.stderr
    assert len(list((tmp_path / "migration").glob("*.bin"))) == 1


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
def test_the_compiled_update_computes_the_eager_losses_and_gradients(activation):
    (eager_losses, eager_grads, eager_td_error) = first_update(activation, compile=False)
    (losses, grads, td_error) = first_update(activation, compile=True)
    # the same random draws (from torch's generator) and parameters: equal up to float rounding
    assert torch.allclose(eager_losses, losses, rtol=1e-5, atol=1e-7)
    assert torch.allclose(eager_grads, grads, rtol=1e-4, atol=1e-6)
    assert grads.abs().max() > 1e-3
    assert td_error.shape == (BATCH,) and torch.allclose(eager_td_error, td_error, rtol=1e-5)


def test_a_compiled_update_is_loaded_from_the_cache_and_computes_what_its_trace_computed(
    tmp_path, monkeypatch
):
    monkeypatch.setenv("MIGRATION_COMPILE_CACHE", str(tmp_path))
    traced = first_update("relu", compile=True)
    assert len(list(tmp_path.glob("*.bin"))) == 1

    def no_trace(*args, **kwargs):
        raise AssertionError("traced again")

    monkeypatch.setattr(compile_cache.torch, "compile", no_trace)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a cached compile it could not use would warn
        loaded = first_update("relu", compile=True)
    for got, expected in zip(loaded, traced, strict=True):  # losses, gradients, TD errors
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


def test_a_cached_compile_that_does_not_fit_is_compiled_anew_with_a_warning(tmp_path, monkeypatch):
    monkeypatch.setenv("MIGRATION_COMPILE_CACHE", str(tmp_path))
    traced = first_update("relu", compile=True)
    (relu_file,) = tmp_path.glob("*.bin")

    def assert_compiled_anew():
        with pytest.warns(UserWarning, match="is not usable .*; compiling anew"):
            again = first_update("relu", compile=True)
        for got, expected in zip(again, traced, strict=True):
            assert torch.allclose(got, expected, rtol=1e-5, atol=1e-7)
        assert relu_file.read_bytes() != stale  # the fitting compile, written over it

    stale = b"not a compiled function"
    relu_file.write_bytes(stale)
    assert_compiled_anew()
    # the SiLU networks' compile under the ReLU networks' key: the check against eager finds it
    first_update("silu", compile=True)
    (silu_file,) = set(tmp_path.glob("*.bin")) - {relu_file}
    stale = silu_file.read_bytes()
    silu_file.replace(relu_file)
    assert_compiled_anew()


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
