"""Host levels: one refinement step as sparse matrices, before any device table exists.

A step is a sparse map ``y = base x`` plus, for a scheme's learnable parameters, terms
``f(table)[index] * (S x)`` added to some of its rows (:class:`HostTerm`), ``f`` one of the named
:data:`BASES` (``"x"``, the parameter itself, unless a scheme's weights are not affine in it).
:func:`host_maps` gives every level's matrix with given parameter values and :func:`compose`
multiplies them. :mod:`subdiv_jax.level_maps` packs the same levels into device tables.
"""

from __future__ import annotations

from functools import reduce
from typing import Callable, NamedTuple

import numpy as np
import scipy.sparse as sp

#: The functions ``f`` of a parameter a term may scale its rows by, by name (plain data in plans
#: and plan files). A map ``sum_k f_k(x) S_k`` in these is exact, with exact derivatives, in ``x``.
BASES: dict[str, Callable] = {
    "x": lambda x: x,
    "x^2": lambda x: x * x,
    "x^2/(1+4x)": lambda x: x * x / (1 + 4 * x),
}


class HostTerm(NamedTuple):
    """A :class:`~subdiv_jax.level_maps.ParameterMap` on the host: its parameter's name, matrix ``[rows, n_in]``, index
    ``[rows]`` (or ``None``: the table's one entry), ``(start, step)`` rows and basis name."""

    name: str
    matrix: sp.csr_matrix
    index: np.ndarray | None
    rows: tuple[int, int] = (0, 1)
    basis: str = "x"


#: The host form of a plan's levels: ``[(base csr [n_out, n_in], [HostTerm, ...]), ...]``.
HostLevels = list[tuple[sp.csr_matrix, list[HostTerm]]]


def csr(rows, cols, weights, shape) -> sp.csr_matrix:
    """COO triplets as a canonical CSR matrix (duplicates summed, zeros dropped)."""
    m = sp.csr_matrix((weights, (rows, cols)), shape=shape)
    m.sum_duplicates()
    m.eliminate_zeros()
    return m


def compose(mats: list[sp.csr_matrix], n_in: int) -> sp.csr_matrix:
    """``mats[-1] @ ... @ mats[0]`` (CSR), the identity ``[n_in, n_in]`` for no matrices."""
    if not mats:
        return sp.identity(n_in, format="csr")
    return reduce(lambda acc, m: (m @ acc).tocsr(), mats[1:], mats[0])


def padded(m: sp.spmatrix, rows: int, cols: int) -> sp.csr_matrix:
    """``m`` with zero rows and columns appended up to ``[rows, cols]``."""
    m = sp.csr_matrix(m)
    indptr = np.concatenate([m.indptr, np.full(rows - m.shape[0], m.indptr[-1])])
    return sp.csr_matrix((m.data, m.indices, indptr), shape=(rows, cols))


def host_maps(host_levels: HostLevels, values: dict[str, np.ndarray]) -> list[sp.csr_matrix]:
    """The map of every level, ``base`` plus its terms with the parameter tables ``values``
    (float64); :func:`compose` multiplies them."""
    mats = []
    for base, terms in host_levels:
        for term in terms:
            table = BASES[term.basis](values[term.name])
            scaled = table[0] * term.matrix if term.index is None else sp.diags(table[term.index]) @ term.matrix
            base = base + _placed(scaled, term.rows, base.shape[0])
        mats.append(base.tocsr())
    return mats


def _placed(m: sp.spmatrix, rows: tuple[int, int], n_rows: int) -> sp.csr_matrix:
    """The rows of ``m`` at rows ``start, start + step, ...`` of an ``[n_rows, n_in]`` matrix."""
    start, step = rows
    coo = sp.coo_matrix(m)
    return sp.csr_matrix((coo.data, (start + step * coo.row, coo.col)), shape=(n_rows, m.shape[1]))
