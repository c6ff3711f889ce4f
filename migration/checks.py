"""The one error for a configuration value out of range, shared by every entry point."""

from __future__ import annotations

from typing import Any


class ConfigError(ValueError):
    """A configuration value outside its allowed range; the one-line message names the field."""


def require(ok: bool, key: str, value: Any, allowed: str) -> None:
    """Raise :class:`ConfigError` ``"<key>=<value> is not allowed: <allowed>"`` unless ``ok``."""
    if not ok:
        raise ConfigError(f"{key}={value!r} is not allowed: {allowed}")
