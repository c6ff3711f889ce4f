"""A ``torch.compile``d function of a replay batch, traced once per machine and kept on disk.

Tracing TorchRL's SACLoss through Dynamo is most of what a compiled update costs before its
first step (thousands of inlined TensorDict calls), and each call then checks thousands of
guards on the loss module's structure.
:func:`compile_batch_function` instead compiles the function ahead of its first call
(``torch.compile(...).aot_compile``), keeps only the guards on the batch's tensors and on
torch's global state, and saves the result in :func:`cache_dir`. A later process with the same
module, batch layout, code and software loads it instead of tracing it (the costs of both:
docs/benchmarks.md).

Dropping the guards on the module is safe because the compiled function belongs to one module
for its whole life, and a saved one is loaded only where

- its key matches (:func:`cache_key`): the modules of the function and of its backend, every
  parameter's and buffer's name, shape and dtype, every reachable module's class and plain
  attributes, the batch's keys, shapes and dtypes, the thread count and CPU capability
  Inductor generated its kernels for, and the versions of Python, torch, TorchRL and
  tensordict;
- every source file it traced hashes as when it was traced;
- its first call computes what the eager function computes on the same batch and random
  draws.

Any failure there compiles anew, with a warning. A function Dynamo cannot compile ahead (not one
graph) is compiled on its first call instead, with all its guards, and a cache that cannot be
written leaves the process its compile.
"""

from __future__ import annotations

import hashlib
import importlib
import inspect
import os
import sys
import unittest.mock
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import tensordict
import torch
import torchrl
from tensordict import TensorDictBase
from torch import nn

from migration.atomic import write_atomic

# Torch's global state a compiled graph depends on (grad mode, default device, ...): their
# guards are kept, with the batch tensors' shapes, dtypes and strides.
GLOBAL_GUARDS = frozenset(
    {
        "GLOBAL_STATE",
        "GRAD_MODE",
        "DEFAULT_DEVICE",
        "DETERMINISTIC_ALGORITHMS",
        "TORCH_FUNCTION_STATE",
        "AUTOGRAD_SAVED_TENSORS_HOOKS",
        "FUNCTORCH_STACK_MATCH",
        "SHAPE_ENV",
    }
)
BATCH_ARGUMENT = "batch"  # the compiled function's one argument


def cache_dir() -> Path:
    """``$MIGRATION_COMPILE_CACHE``, else ``migration/`` in Inductor's cache folder (which
    holds the generated kernels the saved functions were built from)."""
    if os.environ.get("MIGRATION_COMPILE_CACHE"):
        return Path(os.environ["MIGRATION_COMPILE_CACHE"])
    from torch._inductor.runtime.cache_dir_utils import cache_dir as inductor_cache_dir

    return Path(inductor_cache_dir()) / "migration"


def compile_batch_function(
    function: Callable[[TensorDictBase], Any],
    module: nn.Module,
    backend: Callable,
    name: str,
) -> Callable[[TensorDictBase], Any]:
    """``function(batch)`` compiled by ``backend`` on its first call, from the cache if it holds
    it; ``module`` is the one ``nn.Module`` ``function`` reads (from its closure), ``name`` the
    closure variable that holds it."""
    compiled = None

    def call(batch: TensorDictBase) -> Any:
        nonlocal compiled
        if compiled is None:
            compiled = _load_or_compile(function, module, backend, name, batch)
        return compiled(batch)

    return call


def _load_or_compile(function, module, backend, name, batch):
    path = cache_dir() / f"{cache_key(function, module, batch, backend)}.bin"
    if path.exists():
        try:
            loaded = _load(path, function, module, name)
            _check_against_eager(loaded, function, batch)
            return loaded
        except Exception as error:  # stale or unreadable: compile anew over it
            warnings.warn(f"{path} is not usable ({error}); compiling anew", stacklevel=3)
    try:
        compiled = torch.compile(
            function,
            fullgraph=True,
            dynamic=False,
            backend=backend,
            options={"guard_filter_fn": _batch_and_global_guards},
        ).aot_compile(((batch,), {}))
    except Exception as error:  # not one graph, say: compiled on its first call, all guards kept
        warnings.warn(f"compiled without a cache: {error}", stacklevel=3)
        return torch.compile(function, dynamic=False, backend=backend)
    try:
        data = type(compiled).serialize(compiled, {name: module}).serialized_data
        write_atomic(path, lambda file: file.write(data))
    except Exception as error:  # a read-only cache, say: this process still has it
        warnings.warn(f"the compiled update is not kept in {path.parent}: {error}", stacklevel=3)
    return compiled


def cache_key(
    function: Callable, module: nn.Module, batch: TensorDictBase, backend: Callable
) -> str:
    """A hash of what the compiled ``function`` of ``module`` and a batch like ``batch`` is
    specialised on (module docstring); the traced sources are checked on loading."""
    parts: list[Any] = [
        sys.version,
        torch.__version__,
        torchrl.__version__,
        tensordict.__version__,
        torch.get_num_threads(),
        torch.backends.cpu.get_cpu_capability(),
        *_code(function),
        *_code(backend),
        *_structure(module),
    ]
    for key, value in module.state_dict(keep_vars=True).items():
        parts.append((key, tuple(value.shape), str(value.dtype), value.requires_grad))
    # in their order, which the compiled function's guards check: a batch from a buffer restored
    # from a checkpoint holds its keys in another order, and gets a compile of its own
    for key, value in batch.items(include_nested=True, leaves_only=True):
        parts.append((key, tuple(value.shape), str(value.dtype)))
    return hashlib.sha256(repr(parts).encode()).hexdigest()[:32]


def _code(function: Callable) -> tuple[str, str, str]:
    """A function's name and the source of its whole module (which holds what it calls)."""
    source = inspect.getsource(inspect.getmodule(function))
    return function.__module__, function.__qualname__, source


def _structure(module: nn.Module) -> list[tuple]:
    """Every module reachable from ``module`` (registered or not, as SACLoss keeps its networks)
    by its path: its class, its plain attributes, and a leaf's own description
    (``Linear(in_features=7, ...)``, ``SiLU()``). Lists and sets of names are sorted (SACLoss's
    ``in_keys`` come in another order in each process)."""
    described, seen, stack = [], set(), [("", module)]
    while stack:
        path, current = stack.pop()
        if id(current) in seen:
            continue
        seen.add(id(current))
        attributes, children = [], dict(current.named_children())
        for name, value in vars(current).items():
            if isinstance(value, nn.Module):
                children[name] = value
            elif isinstance(value, (bool, int, float, str, type(None))):
                attributes.append((name, value))
            elif isinstance(value, type):
                attributes.append((name, value.__qualname__))
            elif isinstance(value, (list, tuple, set)) and all(
                isinstance(item, (str, tuple)) for item in value
            ):
                attributes.append((name, sorted(map(str, value))))
        leaf = repr(current) if not children else None
        described.append((path, type(current).__qualname__, sorted(attributes), leaf))
        stack.extend((f"{path}.{name}", child) for name, child in reversed(children.items()))
    return described


def _batch_and_global_guards(guards) -> list[bool]:
    return [
        guard.guard_type in GLOBAL_GUARDS
        or (guard.guard_type == "TENSOR_MATCH" and guard.name.startswith(BATCH_ARGUMENT))
        for guard in guards
    ]


def _load(path: Path, function: Callable, module: nn.Module, name: str):
    import torch._dynamo.package as package
    from torch._dynamo.aot_compile import AOTCompiledFunction
    from torch._guards import TracingContext, tracing

    saved_guards_state = package.load_guards_state

    def guards_state_with_module(data: bytes):
        # the saved guards' scope holds a placeholder for the module, which building them
        # looks into (for the dicts whose key order Dynamo checked): put the module there
        state = saved_guards_state(data)
        state.output_graph.local_scope[name] = module
        return state

    # Dynamo re-installs a guard on each imported module while unpickling the guards, which
    # asks for a tracing context
    with (
        unittest.mock.patch.object(package, "load_guards_state", guards_state_with_module),
        tracing(TracingContext(None)),
    ):
        loaded = AOTCompiledFunction.deserialize(
            path.read_bytes(), function.__globals__, {name: module}
        )
    changed = [s.module for s in loaded.source_info().inlined_sources if not _unchanged(s)]
    if changed:
        raise RuntimeError(f"traced code that has changed since: {', '.join(sorted(changed))}")
    return loaded


def _unchanged(source) -> bool:
    """Whether the lines of an inlined source still hash as when the function was traced."""
    from torch._dynamo.package import _hash_sourcelines  # as Dynamo hashed them when saving

    module = importlib.import_module(source.module)
    return _hash_sourcelines(module, source.firstlineno, source.lastlineno) == source.checksum


def _check_against_eager(compiled: Callable, function: Callable, batch: TensorDictBase) -> None:
    """Raise unless ``compiled(batch)`` computes ``function(batch)`` (the same random draws, up
    to float rounding); the compiled call's draws are the ones that count."""
    state = torch.get_rng_state()
    expected = _leaves(function(batch.clone()))
    torch.set_rng_state(state)
    got = _leaves(compiled(batch.clone()))  # with grad, as compiled (its guards check)
    torch.set_rng_state(state)
    if len(got) != len(expected) or not all(
        g.shape == e.shape and torch.allclose(g, e, rtol=1e-4, atol=1e-6)
        for g, e in zip(got, expected, strict=True)
    ):
        raise RuntimeError("computes other values than the eager function")


def _leaves(value: Any) -> list[torch.Tensor]:
    if isinstance(value, torch.Tensor):
        return [value.detach()]
    if isinstance(value, TensorDictBase):
        items = value.items(include_nested=True, leaves_only=True)
        return [v.detach() for _, v in sorted(items, key=lambda item: str(item[0]))]
    return [leaf for item in value for leaf in _leaves(item)]
