"""Pull streaming: ``f_i(x, t+1) = f*_i(x - c_i, t)``, one shifted read per population.

A shift is a slice plus a constant pad, which ``torch.compile`` turns into an offset (and
vectorisable) load inside the fused step. The values a shift brings in from outside the
cell are placeholders: :mod:`migration.flows.lbm.boundaries` replaces them.
"""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor


def shift(plane: Tensor, cx: int, cy: int) -> Tensor:
    """``out[y, x] = plane[y - cy, x - cx]``, zero where ``(y - cy, x - cx)`` is outside.

    Args:
        plane: ``[ny, nx]``.
        cx, cy: lattice velocity components in ``{-1, 0, 1}``.

    Returns:
        ``[ny, nx]``, same dtype and device.
    """
    if cx == 0 and cy == 0:
        return plane
    ny, nx = plane.shape
    src = plane[max(-cy, 0) : ny - max(cy, 0), max(-cx, 0) : nx - max(cx, 0)]
    # F.pad order: (left, right, top, bottom) = (x_lo, x_hi, y_lo, y_hi)
    return F.pad(src, (max(cx, 0), max(-cx, 0), max(cy, 0), max(-cy, 0)))
