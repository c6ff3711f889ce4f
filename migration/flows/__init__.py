"""Flow fields: physics only, no reinforcement learning in here."""

from migration.flows.base import Flow
from migration.flows.double_gyre import DoubleGyre

__all__ = ["DoubleGyre", "Flow"]
