"""TorchRL environments: agents, kinematics, reward, termination."""

from migration.envs.migration_env import (
    ARRIVED,
    LEFT_DOMAIN,
    OUTCOME_NAMES,
    RUNNING,
    TIMED_OUT,
    MigrationEnv,
    TaskParams,
)

__all__ = [
    "ARRIVED",
    "LEFT_DOMAIN",
    "OUTCOME_NAMES",
    "RUNNING",
    "TIMED_OUT",
    "MigrationEnv",
    "TaskParams",
]
