"""Wall conditions at half-way between the outermost nodes and the walls.

The cell holds ``ny x nx`` nodes at ``((i + 1/2) dx, (j + 1/2) dx)``; the walls lie at
``x = 0, L`` and ``y = 0, H``. A population whose source ``x - c_i`` lies beyond a wall is
replaced after streaming:

* no-slip, half-way bounce-back: ``f_i(x) = f*_opp(i)(x)``;
* fixed temperature, anti-bounce-back: ``g_i(x) = -g*_opp(i)(x) + 2 w_i T_wall``
  (Ginzburg, Adv. Water Resour. 28, 1171 (2005)), second-order accurate;
* adiabatic, bounce-back of ``g``: zero diffusive flux through the wall.
"""

from __future__ import annotations

import torch
from torch import Tensor


def node_indices(ny: int, nx: int, device: torch.device) -> tuple[Tensor, Tensor]:
    """Row index ``[ny, 1]`` and column index ``[1, nx]`` (int64), for masks by broadcasting."""
    row = torch.arange(ny, device=device).view(ny, 1)
    col = torch.arange(nx, device=device).view(1, nx)
    return row, col


def beyond_side_wall(cx: int, col: Tensor, nx: int) -> Tensor | None:
    """Nodes ``[1, nx]`` whose source ``x - cx`` lies beyond the left or right wall, or None."""
    if cx == 1:
        return col == 0
    if cx == -1:
        return col == nx - 1
    return None


def beyond_bottom_or_top(cy: int, row: Tensor, ny: int) -> Tensor | None:
    """Nodes ``[ny, 1]`` whose source ``y - cy`` lies below the bottom or above the top wall."""
    if cy == 1:
        return row == 0
    if cy == -1:
        return row == ny - 1
    return None


def either(a: Tensor | None, b: Tensor | None) -> Tensor | None:
    """Union of two optional masks (broadcast to ``[ny, nx]`` when both are given)."""
    if a is None:
        return b
    if b is None:
        return a
    return a | b


def bounce_back(streamed: Tensor, reflected: Tensor, mask: Tensor | None) -> Tensor:
    """No-slip wall at rest: take the reflected post-collision population where ``mask``."""
    return streamed if mask is None else torch.where(mask, reflected, streamed)


def anti_bounce_back(
    streamed: Tensor, reflected: Tensor, mask: Tensor | None, weight: float, t_wall: Tensor | float
) -> Tensor:
    """Dirichlet temperature ``t_wall`` where ``mask``: ``-g*_opp + 2 w_i T_wall``."""
    if mask is None:
        return streamed
    return torch.where(mask, 2.0 * weight * t_wall - reflected, streamed)
