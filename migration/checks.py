"""The errors of refused input, shared by every entry point: a configuration value out of range,
a damaged file of a run folder; and the one-line form of an error's message."""

from __future__ import annotations

import math
from dataclasses import fields, is_dataclass
from typing import Any


class ConfigError(ValueError):
    """A configuration value outside its allowed range; the one-line message names the field."""


class DamagedFileError(ValueError):
    """A file of a run folder that does not parse, or does not match what was recorded when it
    was written; the message names the file. Refused, never repaired."""


def one_line(error: BaseException) -> str:
    """``"<type>: <first line of the message>"``, at most 200 characters of it."""
    text = str(error).strip()
    return f"{type(error).__name__}: {text.splitlines()[0][:200] if text else ''}"


def require(ok: bool, key: str, value: Any, allowed: str) -> None:
    """Raise :class:`ConfigError` ``"<key>=<value> is not allowed: <allowed>"`` unless ``ok``."""
    if not ok:
        raise ConfigError(f"{key}={value!r} is not allowed: {allowed}")


def require_finite(node: Any, prefix: str = "") -> None:
    """Refuse a NaN or infinite float anywhere in a (nested) dataclass config."""
    for f in fields(node):
        value, key = getattr(node, f.name), f"{prefix}{f.name}"
        if is_dataclass(value):
            require_finite(value, f"{key}.")
        values = value if isinstance(value, list | tuple) else [value]
        for v in values:
            if isinstance(v, float):
                require(math.isfinite(v), key, value, "a finite number")
