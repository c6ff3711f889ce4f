"""The memory layout of the fused step: each population a flat plane with a one-node halo.

A plane holds the ``ny x nx`` nodes of one population row by row, inside a frame of one
halo node on every side, so a row is ``stride = nx + 2`` values long. Flattened, the pull
``f_i(x) = f*_i(x - c_i)`` of every node in the cell is one contiguous slice of the plane,
``plane[start - (cy * stride + cx) : ... + span]``: a plain offset load, with no index
arithmetic and no masks. The halo holds what the walls return
(:mod:`migration.flows.lbm.halo`), so a pull that reaches beyond a wall reads the wall
condition. The slice
that starts at the first node and ends at the last one also covers the halo columns
between rows (2 of every ``stride`` values): the step computes values there too, and the
halo fill overwrites them.

``lead`` unused values before the frame put the first node on a 64-byte boundary, so the
step's stores are aligned.

Index ``k`` of the computed span is node ``(row, col) = divmod(k + stride + 1, stride)``
of the frame, i.e. cell node ``(row - 1, col - 1)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

ALIGN_BYTES = 64  # a cache line, and one AVX-512 register


@dataclass(frozen=True)
class PaddedLayout:
    """Where each node of an ``ny x nx`` cell lives in a flat plane.

    Args:
        ny, nx: nodes across the height and the width of the cell.
        itemsize: bytes per value (4 for float32, 8 for float64).
    """

    ny: int
    nx: int
    itemsize: int = 4

    @property
    def stride(self) -> int:
        """Values per framed row, ``nx + 2``."""
        return self.nx + 2

    @property
    def lead(self) -> int:
        """Unused values before the frame, so that :attr:`start` is 64-byte aligned."""
        per_line = max(1, ALIGN_BYTES // self.itemsize)
        return -(self.stride + 1) % per_line

    @property
    def start(self) -> int:
        """Flat index of cell node ``(0, 0)``."""
        return self.lead + self.stride + 1

    @property
    def span(self) -> int:
        """Values from cell node ``(0, 0)`` to ``(ny - 1, nx - 1)``, halo columns included."""
        return (self.ny - 1) * self.stride + self.nx

    @property
    def size(self) -> int:
        """Length of a plane: lead, frame and the trailing halo row."""
        return self.lead + (self.ny + 2) * self.stride

    def pull(self, plane: Tensor, cx: int, cy: int) -> Tensor:
        """``f(x - c)`` over the span: the slice of ``plane`` ``[size]`` shifted by ``c``."""
        begin = self.start - (cy * self.stride + cx)
        return plane[begin : begin + self.span]

    def here(self, plane: Tensor) -> Tensor:
        """``plane`` over the span, unshifted: ``[span]``, a view."""
        return plane[self.start : self.start + self.span]

    def cell(self, plane: Tensor) -> Tensor:
        """The ``[ny, nx]`` view of the cell nodes of ``plane`` ``[size]`` (writes go through)."""
        frame = plane[self.lead : self.size].view(self.ny + 2, self.stride)
        return frame[1:-1, 1:-1]

    def new_plane(self, dtype: torch.dtype, device: torch.device | str) -> Tensor:
        """A zero plane ``[size]``."""
        return torch.zeros(self.size, dtype=dtype, device=device)
