"""The solver config: values out of range are refused naming the field."""

from __future__ import annotations

import pytest

from migration.flows.lbm import (
    ConfigError,
    RayleighBenardSolver,
)
from tests.flows.lbm.helpers import small


@pytest.mark.parametrize(
    ("field", "value"),
    [("ra", -1.0), ("pr", 0.0), ("resolution", 4), ("mach", 0.5), ("dtype", "float16")],
)
def test_out_of_range_values_are_refused_naming_the_field(field, value):
    with pytest.raises(ConfigError, match=rf"^flow\.{field}="):
        RayleighBenardSolver(small(**{field: value}))


@pytest.mark.parametrize(
    ("field", "overrides"),
    [
        ("duration", {"duration": float("inf")}),
        ("sample_every", {"sample_every": 1e-300}),  # 1e300 samples: a hang, not a run
        ("sample_every", {"duration": 1e300, "average_from": 0.0}),
        ("seed", {"seed": -1}),
        ("seed", {"seed": 2**63}),
        ("device", {"device": "gpu"}),
        ("aspect_ratio", {"aspect_ratio": 1e-9}),  # a cell one node wide
        ("resolution", {"resolution": 10**6}),  # larger than any memory here
    ],
)
def test_degenerate_values_are_refused_before_any_work(field, overrides):
    from migration.flows.lbm import validate

    with pytest.raises(ConfigError, match=rf"^flow\.{field}="):
        validate(small(**overrides))


def test_cuda_is_refused_where_this_torch_has_none():
    import torch

    from migration.flows.lbm import validate

    if torch.cuda.is_available():
        with pytest.raises(ConfigError, match=r"^flow\.device='cuda:99'"):
            validate(small(device="cuda:99"))
    else:
        with pytest.raises(ConfigError, match="this torch has no CUDA"):
            validate(small(device="cuda"))
