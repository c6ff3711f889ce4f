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
