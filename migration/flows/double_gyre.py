"""The unsteady double-gyre flow (Shadden, Lekien & Marsden 2005; paper eqs. 6-8)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from migration.checks import require
from migration.flows.base import Flow


@dataclass
class DoubleGyreConfig:
    """Double gyre, paper eqs. 6-8 (Shadden et al. 2005 defaults)."""

    name: str = "double_gyre"
    A: float = 0.1  # velocity amplitude; paper sweeps 0.01 <= A <= 1
    eps: float = 0.25  # oscillation amplitude of the separatrix; paper sweeps 0.025 <= eps <= 2.5
    omega: float = 2 * math.pi / 10  # angular frequency; paper sweeps 0.2pi/10 <= omega <= 2pi

    has_temperature = False  # class attributes, not config fields
    domain = (2.0, 1.0)  # [0, length] x [0, height]

    def check(self, prefix: str = "flow") -> None:
        require(0 < self.A <= 10, f"{prefix}.A", self.A, "0 < A <= 10")
        require(0 <= self.eps <= 10, f"{prefix}.eps", self.eps, "0 <= eps <= 10")
        require(0 <= self.omega <= 100, f"{prefix}.omega", self.omega, "0 <= omega <= 100")

    def build(self) -> DoubleGyre:
        return DoubleGyre(A=self.A, eps=self.eps, omega=self.omega)


class DoubleGyre(Flow):
    """Analytic, divergence-free double gyre on ``[0, 2] x [0, 1]``.

    Stream function (paper eq. 6): ``psi = A sin(pi f(x, t)) sin(pi y)`` with
    ``f = a(t) x^2 + b(t) x``, ``a = eps sin(omega t)``, ``b = 1 - 2 eps sin(omega t)`` (eq. 8).
    Velocity ``u = -dpsi/dy``, ``v = dpsi/dx``. The paper's printed eq. 7b drops ``df/dx`` and
    has the wrong sign; the stream-function form used here is divergence-free and has no
    normal velocity on the boundary.
    """

    length = 2.0
    height = 1.0

    def __init__(self, A: float = 0.1, eps: float = 0.25, omega: float = 2 * math.pi / 10):
        super().__init__()
        self.A = A
        self.eps = eps
        self.omega = omega

    @property
    def max_speed(self) -> float:
        # |u| <= pi A and |v| <= pi A max|df/dx| with df/dx = 2 a x + b in [1 - 2 eps, 1 + 2 eps].
        return math.pi * self.A * math.hypot(1.0, 1.0 + 2.0 * abs(self.eps))

    @property
    def period(self) -> float | None:
        return 2 * math.pi / self.omega if self.omega > 0 else None

    def velocity(self, pos: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        x, y = pos.unbind(-1)
        s = self.eps * torch.sin(self.omega * t)  # [N]
        f = s * x * x + (1.0 - 2.0 * s) * x  # eq. 8, [N]
        df_dx = 2.0 * s * x + (1.0 - 2.0 * s)
        u = -math.pi * self.A * torch.sin(math.pi * f) * torch.cos(math.pi * y)  # eq. 7a
        v = math.pi * self.A * torch.cos(math.pi * f) * torch.sin(math.pi * y) * df_dx
        return torch.stack((u, v), dim=-1)

    def extra_repr(self) -> str:
        return f"A={self.A}, eps={self.eps}, omega={self.omega:.4f}"
