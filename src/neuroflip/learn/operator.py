"""DESIGN.md's discrete operator on FLUID cells, for L_d and residuals in torch.

L p_c = sum over FLUID neighbours of p_n - diag_c p_c, where diag_c is the
record's stored diagonal: the non-SOLID neighbour count k_c (AIR ones hold
p = 0, SOLID ones are Neumann and drop out) plus the ghost-fluid terms of the
free surface where the simulation used them. The neighbour table comes from the
simulator's own assembly of the frame record, so training and simulation share
one operator.
"""

from __future__ import annotations

import numpy as np
import torch

from neuroflip.sim.poisson import operator_tables


def frame_system(flags, div, border, diag=None):
    """The frame's system: cells (n, 3), neighbour table (n, 6; -1 = not FLUID),
    the diagonal (n,; the stored ``diag``, or k_c for records without one), d_hat (n,)."""
    cells, nbr, diag, _, _ = operator_tables(np.ascontiguousarray(flags), np.asarray(border),
                                             diag)
    d = np.asarray(div)[cells[:, 0], cells[:, 1], cells[:, 2]]
    return cells, nbr, diag, d


def apply_L(p, nbr, diag):
    """L p for a batch of cells: p (n,), nbr (n, 6) long with -1, diag (n,)."""
    valid = nbr >= 0
    gathered = torch.where(valid, p[nbr.clamp(min=0)], torch.zeros((), dtype=p.dtype))
    return gathered.sum(dim=1) - diag * p
