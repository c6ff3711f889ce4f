"""Trainable flows, one module each: a flow's config schema, its task defaults, its figures.

A module here that defines ``CASE = Case(...)`` is a flow that ``python -m migration.train
flow=<name>`` trains in: its schema (a dataclass with ``name``, ``check()`` and ``build()``) is
registered as the Hydra option ``flow=<name>``, which also sets the ``env`` defaults of its
task (start, goal, propulsion bound, time step, ...). Adding a flow is adding a module.
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cache
from typing import Any

from hydra.core.config_store import ConfigStore


@dataclass(frozen=True)
class Case:
    """A trainable flow.

    Attributes:
        name: the Hydra option, ``flow=<name>``, and the schema's ``name`` field.
        schema: the flow's config dataclass, with ``check()`` (range checks raising
            :class:`migration.checks.ConfigError`) and ``build() -> Flow``.
        defaults: what choosing this flow sets besides ``flow``, by top-level group: ``env``
            (the task: start, goal, propulsion bound, time step, ...), and where the flow needs
            it ``eval`` (how many releases), ``solved`` (the bar) and ``train`` (how often to
            evaluate).
        figures: ``figures(out, evaluation, episodes, failures) -> list[Path]`` draws the
            paper's figures of an evaluation (:class:`migration.metrics.Evaluation`) into
            ``out``; ``episodes`` are the training episodes (``logs.read_episodes``) or None,
            ``failures`` the first failed validation releases of training
            (``logs.read_failures``).
    """

    name: str
    schema: type
    defaults: dict[str, dict[str, Any]] = field(default_factory=dict)
    figures: Callable[..., list] | None = None


@cache
def cases() -> dict[str, Case]:
    """Every ``CASE`` defined by a module of this package, by name."""
    found = {}
    for module in pkgutil.iter_modules(__path__):
        case = getattr(importlib.import_module(f"{__name__}.{module.name}"), "CASE", None)
        if isinstance(case, Case):
            found[case.name] = case
    return found


def register_flows() -> None:
    """Each case as the Hydra option ``flow=<name>`` of the global package: it sets ``flow`` to
    its schema and the other groups to its defaults (``.hydra/config.yaml`` then holds the
    values a run really used)."""
    store = ConfigStore.instance()
    for case in cases().values():
        node = {"flow": case.schema, **{group: dict(v) for group, v in case.defaults.items()}}
        store.store(group="flow", name=case.name, node=node, package="_global_")
