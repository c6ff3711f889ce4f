"""The walls of the fused step, as values written into the halo of every plane.

A population ``i`` at a cell node ``n`` whose source ``n - c_i`` lies beyond a wall is read,
by the fused step's plain pull, from the halo node ``h = n - c_i`` of its plane; each halo
node of a plane is read by at most that one cell node. Writing there the condition of
:mod:`migration.flows.lbm.boundaries` at ``n`` takes every wall out of the loop over the
nodes:

* ``f*_opp(i)(n)``, bounce-back, for the flow on every wall and for the temperature on
  the side walls (adiabatic);
* ``2 w_i T_wall - g*_opp(i)(n)``, anti-bounce-back, for the temperature at the bottom
  (``T_hot``) and the top (``T_cold``).

The step writes its span, which covers the halo columns between rows, so the fill writes
0 into the halo columns a plane does not read. The 14 planes of a state are the rows of
one ``[14, size]`` tensor, so that the fill is one gather and one scatter over all of them.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from migration.flows.lbm.layout import PaddedLayout
from migration.flows.lbm.stencils import D2Q5, D2Q9

# The 14 planes of a state: 9 flow populations, then 5 temperature populations.
VELOCITIES = D2Q9.velocities + D2Q5.velocities
OPPOSITE = D2Q9.opposite + tuple(D2Q9.q + i for i in D2Q5.opposite)
WEIGHTS = D2Q9.weights + D2Q5.weights


@dataclass(frozen=True)
class HaloLinks:
    """What the walls write into the halos of a state ``[14, size]``, over ``k`` halo nodes.

    ``flat[halo] = sign * flat[source] + hot * T_hot + cold * T_cold`` on the flattened state.

    Attributes:
        halo: flat indices of the halo nodes written, int64 ``[k]``.
        source: flat indices of the cell nodes ``n = h + c_i`` of plane ``opp(i)`` mirrored
            (any cell node where ``sign = 0``), int64 ``[k]``.
        weights: ``[3, k]``: ``sign`` (1 bounce-back, -1 anti-bounce-back, 0 unread), then
            ``hot`` and ``cold`` (``2 w_i`` at the bottom and the top halo rows of a
            temperature population, else 0).
    """

    halo: Tensor
    source: Tensor
    weights: Tensor


def halo_links(layout: PaddedLayout, dtype: torch.dtype, device: torch.device | str) -> HaloLinks:
    """The :class:`HaloLinks` of a state on ``layout``."""
    ny, nx, stride, size = layout.ny, layout.nx, layout.stride, layout.size
    row, col = torch.meshgrid(torch.arange(ny + 2), torch.arange(stride), indexing="ij")
    on_halo = (row == 0) | (row == ny + 1) | (col == 0) | (col == nx + 1)
    row, col = row[on_halo], col[on_halo]  # frame coordinates of every halo node
    halo_column = (row >= 1) & (row <= ny)  # written by the step's span
    halos, sources, weights = [], [], []
    for i, (cx, cy) in enumerate(VELOCITIES):
        node_row, node_col = row + cy, col + cx  # the cell node n = h + c_i
        read = (node_row >= 1) & (node_row <= ny) & (node_col >= 1) & (node_col <= nx)
        keep = read | halo_column
        fixed = read & (cy != 0) & (i >= D2Q9.q)  # a temperature population from bottom/top
        node = torch.where(read, layout.lead + node_row * stride + node_col, layout.start)
        twice_weight = 2.0 * WEIGHTS[i]
        link = torch.stack(
            (
                torch.where(fixed, -1.0, read.double()),
                twice_weight * (fixed & (row == 0)).double(),
                twice_weight * (fixed & (row == ny + 1)).double(),
            )
        )
        halos.append(i * size + (layout.lead + row * stride + col)[keep])
        sources.append(OPPOSITE[i] * size + node[keep])
        weights.append(link[:, keep])
    return HaloLinks(
        halo=torch.cat(halos).to(device),
        source=torch.cat(sources).to(device),
        weights=torch.cat(weights, 1).to(dtype=dtype, device=device),
    )


def fill_halos(state: Tensor, links: HaloLinks, t_hot: Tensor, t_cold: Tensor) -> None:
    """Write the walls into the halos of ``state`` ``[14, size]``, whose cells are set.

    Reads only cell nodes and writes only halo nodes: one gather, one scatter.

    Args:
        state: the 14 planes of a state, contiguous.
        links: :func:`halo_links` of its layout.
        t_hot, t_cold: the bottom and top wall temperatures, 0-dim.
    """
    flat = state.view(-1)
    sign, hot, cold = links.weights.unbind()
    wall = hot * t_hot + cold * t_cold  # 2 w_i T_wall, or 0, [k]
    flat.index_put_((links.halo,), sign * flat[links.source] + wall)
