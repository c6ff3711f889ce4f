"""The ``torch.compile`` backend of the compiled SAC update: Inductor with the changes the update
needs (:func:`update_backend`), and the workarounds that keep its compile in Inductor's and our
own cache (:mod:`migration.agents.compile_cache`)."""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch._inductor import config as inductor_config

# ReLU's backward, which the compiled update keeps undecomposed (update_backend)
RELU_BACKWARD = torch.ops.aten.threshold_backward.default


def update_backend(graph: torch.fx.GraphModule, example_inputs: list) -> Callable:
    """Inductor, the ``torch.compile`` backend, with two changes for the SAC update.

    - The policy's noise is drawn from torch's own generator (``fallback_random``), as in the
      eager update, so that ``seed`` decides it and a compiled update's losses and gradients
      are the eager update's up to float rounding.
    - ReLU's backward stays ``threshold_backward(grad, output)``, the kernel eager autograd
      runs, instead of its decomposition ``where(output <= 0, 0, grad)``. Decomposed, the
      partitioner keeps the bool mask ``output <= 0`` for the backward, and Inductor's store of
      a bool tensor is slow on the CPU (docs/benchmarks.md); kept, it reads the float output,
      which the next Linear's backward keeps anyway. The forward ReLU is still fused.
      (AOTAutograd's ``aggressive_recomputation`` would spare the masks too, but it recomputes
      the policy's random draws in the backward: the actor's gradients would come from other
      noise than its loss.)
    """
    from torch._inductor.compile_fx import compile_fx  # a slow import: only to compile

    _fall_back_to_eager_relu_backward()
    with inductor_config.patch(fallback_random=True):
        return compile_fx(graph, example_inputs, decompositions=_update_decompositions())


def _fall_back_to_eager_relu_backward() -> None:
    """Register eager ``threshold_backward`` as Inductor's kernel for ReLU's backward.

    Left undecomposed, Inductor would make this fallback itself at the first compile, as for any
    operator it has no lowering for, but with a check meant for torch's own CI: wherever the
    environment variable ``CI`` is set (GitHub Actions sets it), an implicit fallback for an
    operator that has a decomposition raises an AssertionError. Registered here, it is the same
    fallback (eager's kernel, contiguous inputs as for an implicit fallback in a backward)
    without the check.
    """
    from torch._inductor import lowering

    if RELU_BACKWARD not in lowering.lowerings:
        lowering.make_fallback(
            RELU_BACKWARD,
            layout_constraint=lowering.require_contiguous,
            warn=False,
            get_decomp_fn=_update_decompositions,
        )


class _Decompositions(dict):
    """Decompositions by operator, which pickle as the names of their operators.

    Inductor's graph cache keys on the pickled table, and some of its functions are C++
    functions, which do not pickle: without this, Inductor would compile the update anew in
    every process. The names say which operators are decomposed, so that another
    table keys other code; torch's version, also in the key, says how.
    """

    def __reduce__(self):
        return _inductor_decompositions, (tuple(sorted(str(op) for op in self)),)


def _inductor_decompositions(names: tuple[str, ...] | None = None) -> _Decompositions:
    """Inductor's decompositions under ``fallback_random``: of the operators ``names``, else
    all of them."""
    from torch._inductor.decomposition import select_decomp_table

    with inductor_config.patch(fallback_random=True):  # the table depends on it
        table = select_decomp_table()
    if names is not None:
        wanted = set(names)
        table = {op: f for op, f in table.items() if str(op) in wanted}
    return _Decompositions(table)


def _update_decompositions() -> _Decompositions:
    """Inductor's decompositions under ``fallback_random``, less ReLU's backward's."""
    table = _inductor_decompositions()
    table.pop(RELU_BACKWARD, None)
    return table
