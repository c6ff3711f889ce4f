"""Flow fields: physics only, no reinforcement learning in here."""

from __future__ import annotations

from typing import Any

from migration.flows.base import Flow
from migration.flows.double_gyre import DoubleGyre

__all__ = ["DoubleGyre", "Flow", "make_flow"]


def make_flow(cfg: Any) -> Flow:
    """Build the flow a config names (``cfg.name``, plus that flow's parameters)."""
    if cfg.name == "double_gyre":
        return DoubleGyre(A=cfg.A, eps=cfg.eps, omega=cfg.omega)
    raise ValueError(f"flow={cfg.name!r} is not allowed: one of ['double_gyre']")
