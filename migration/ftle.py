"""``python -m migration.ftle``: the FTLE field of a flow over a time window.

``python -m migration.ftle --t0 0 --horizon 10`` computes the forward and backward finite-time
Lyapunov exponents (Shadden et al. 2005; :mod:`migration.flows.lyapunov`) of the default double
gyre released at ``t0`` over ``horizon``, and writes ``ftle.pt`` (the nodes and both fields)
and ``Fig-FTLE.png`` into ``--out`` (default ``outputs/ftle/<flow>/t0=<t0>-horizon=<horizon>``).
``--flow rayleigh_benard`` reads the recorded flow (found or produced as training does), and
``key=value`` arguments set its fields (``eps=0``, ``seed=1``), checked as a run's are. Times
are in the flow's own units (the agent's: for Rayleigh-Benard, ``flow.units``).
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

from migration.arguments import int_in
from migration.atomic import save_torch_atomic
from migration.cases import cases
from migration.checks import ConfigError
from migration.flows.lyapunov import FTLEField, ftle_field


def flow_config(name: str, overrides: list[str]) -> Any:
    """The config of flow ``name`` with ``key=value`` ``overrides`` of its fields, typed and
    range-checked (its schema's ``check``); a bad one refused by name."""
    node = OmegaConf.structured(cases()[name].schema)
    for text in overrides:
        key, sep, value = text.partition("=")
        key = key.removeprefix("flow.")
        if not sep or not key:
            raise ConfigError(f"{text!r} is not allowed: a field of the flow as key=value")
        try:
            OmegaConf.update(node, key, yaml_value(value), merge=True, force_add=False)
        except OmegaConfBaseException as error:
            reason = str(error).splitlines()[0]
            raise ConfigError(f"flow.{key}={value!r} is not allowed: {reason}") from None
    config = OmegaConf.to_object(node)
    config.check()
    return config


def yaml_value(text: str) -> Any:
    """``0.1`` as a float, ``true`` as a bool, ``null`` as None, other text as it is."""
    return OmegaConf.create(f"v: {text}")["v"] if text.strip() else text


def check_window(flow: Any, t0: float, horizon: float) -> None:
    """Refuse a window a recorded flow does not hold, naming ``--t0`` and the allowed range."""
    end = getattr(flow, "duration", None)
    if end is not None and not (0 <= t0 <= end):
        raise ConfigError(f"--t0={t0:g} is not allowed: a time in [0, {end:g}] of the recording")
    if end is not None and t0 + horizon > end and t0 - horizon < 0:
        raise ConfigError(
            f"--horizon={horizon:g} is not allowed: a window from t0={t0:g} inside the "
            f"recording [0, {end:g}] forward or backward (at most {max(end - t0, t0):g})"
        )


def figure(field: FTLEField, title: str):
    """The forward (repelling) and backward (attracting) FTLE fields side by side."""
    import matplotlib.pyplot as plt

    from migration import plots  # noqa: F401  (the Agg backend, as every figure)

    fig, axes = plt.subplots(1, 2, figsize=(12, 3.6), constrained_layout=True)
    extent = (0, float(field.x[-1]), 0, float(field.y[-1]))
    for ax, values, label in (
        (axes[0], field.forward[0], "forward (repelling)"),
        (axes[1], field.backward[0], "backward (attracting)"),
    ):
        image = ax.imshow(values.numpy(), origin="lower", extent=extent, cmap="magma")
        ax.set_aspect("equal")
        ax.set_title(f"{label} FTLE, {title}")
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        fig.colorbar(image, ax=ax, shrink=0.8)
    return fig


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m migration.ftle", description=__doc__)
    parser.add_argument("overrides", nargs="*", metavar="key=value", help="fields of the flow")
    parser.add_argument("--flow", choices=sorted(cases()), default="double_gyre")
    parser.add_argument("--t0", type=float, default=0.0, help="release time (default 0)")
    parser.add_argument("--horizon", type=float, default=10.0, help="window length, > 0")
    parser.add_argument(
        "--resolution", type=int_in(3, 4097), default=257, help="nodes across the length"
    )
    parser.add_argument("--out", type=Path, help="folder to write into")
    args = parser.parse_args(argv)
    if not (math.isfinite(args.t0) and args.t0 >= 0):
        parser.error(f"argument --t0: {args.t0!r} is not allowed: a finite time >= 0")
    if not (math.isfinite(args.horizon) and args.horizon > 0):
        parser.error(f"argument --horizon: {args.horizon!r} is not allowed: a finite time > 0")
    try:
        config = flow_config(args.flow, args.overrides)
        flow = config.build()
        check_window(flow, args.t0, args.horizon)
        print(f"advecting {args.resolution} x {args.resolution // 2} particles each way ...")
        field = ftle_field(flow, [args.t0], args.horizon, nx=args.resolution)
        out = args.out or Path("outputs/ftle") / args.flow / (
            f"t0={args.t0:g}-horizon={args.horizon:g}"
        )
        save_torch_atomic(out / "ftle.pt", {**vars(field), "flow": asdict(config)})
        from migration import plots

        title = f"t0 = {args.t0:g}, over {args.horizon:g}"
        plots.save_figures(out, {"Fig-FTLE": figure(field, title)})
    except (OSError, ValueError, RuntimeError) as error:
        print(f"error: {error}", file=sys.stderr)
        raise SystemExit(1) from None
    print(f"written to {out}")


if __name__ == "__main__":
    main()
