"""The eigen-analysis of a local subdivision matrix: its spectrum and the criteria (:func:`analyse`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .charmap import CharacteristicMap, curve_map, surface_map
from .local import curve_schemes, local_matrix, quad_scheme
from .neighbourhood import LocalMatrix

_TOL = 1e-9


@dataclass(frozen=True)
class Analysis:
    """Eigen-analysis of a local subdivision matrix (:func:`analyse`).

    Attributes:
        scheme, valence, boundary, options: what was analysed.
        local: the :class:`LocalMatrix` (``local.matrix`` is the subdivision matrix).
        eigenvalues: ``[N]`` sorted by decreasing magnitude (then real part); real where all are.
        eigenvectors: ``[N, N]`` right eigenvectors, column ``i`` for ``eigenvalues[i]``.
        left_eigenvectors: ``[N, N]`` left eigenvectors (columns), in the same order.
        bounded: every ``|lambda| <= 1``.
        affine: the rows sum to 1 (``lambda = 1`` with the eigenvector of ones).
        unit_simple: ``lambda_0 = 1`` is simple and its eigenvector is the vector of ones.
        subdominant: ``(lambda_1, lambda_2)`` (curves: ``(lambda_1,)``).
        subdominant_pair: surfaces: the pair is real, positive, equal (interior) or not
            (boundary), with a 2-d eigenspace; curves: ``lambda_1`` real, positive, simple.
        reif: the eigenvalue condition (:mod:`subdiv_jax.analysis`).
        characteristic_map: :class:`CharacteristicMap` (``None`` where the pair is not real).
        smooth: all criteria hold.
    """

    scheme: str
    valence: int | None
    boundary: bool
    options: dict
    local: LocalMatrix
    eigenvalues: np.ndarray
    eigenvectors: np.ndarray
    left_eigenvectors: np.ndarray
    bounded: bool
    affine: bool
    unit_simple: bool
    subdominant: tuple
    subdominant_pair: bool
    reif: bool
    characteristic_map: CharacteristicMap | None
    smooth: bool
    curve: bool = field(default=False)

    @property
    def matrix(self) -> np.ndarray:
        return self.local.matrix

    def leading(self, count: int = 5) -> np.ndarray:
        """The first ``count`` eigenvalues."""
        return self.eigenvalues[:count]

    def criteria(self) -> dict:
        """The criteria by name, for printing."""
        cmap = self.characteristic_map
        return {
            "bounded by 1": self.bounded,
            "rows sum to 1": self.affine,
            "lambda_0 = 1 simple, eigenvector of ones": self.unit_simple,
            "subdominant": self.subdominant_pair,
            "Reif's eigenvalue condition": self.reif,
            "characteristic map regular": None if cmap is None else cmap.regular,
            "characteristic map injective": None if cmap is None else cmap.injective,
            "smooth (C1)": self.smooth,
        }

    def summary(self) -> str:
        head = f"{self.scheme}" + ("" if self.valence is None else f", valence {self.valence}")
        head += ", boundary" if self.boundary else ""
        lines = [f"{head}: {len(self.eigenvalues)}x{len(self.eigenvalues)} matrix "
                 f"(neighbourhood {self.local.ring}, {self.local.steps} step{'s' if self.local.steps > 1 else ''})",
                 "eigenvalues: " + ", ".join(format_eigenvalue(x) for x in self.leading(8))]
        lines += [f"  {name}: {'-' if ok is None else ('yes' if ok else 'no')}" for name, ok in self.criteria().items()]
        return "\n".join(lines)


def format_eigenvalue(x, digits: int = 6) -> str:
    x = complex(x)
    if abs(x.imag) < 1e-12:
        return f"{x.real:.{digits}g}"
    return f"{x.real:.{digits}g}{x.imag:+.{digits}g}j"


def analyse(scheme: str, valence: int | None = None, boundary: bool = False, *, ring: int | None = None,
            map_levels: int = 3, **scheme_options) -> Analysis:
    """Eigen-analysis of ``scheme`` around a vertex of ``valence`` (see :mod:`subdiv_jax.analysis`).

    The matrix analysed is that of ``N_ring``, by default one ring more than
    :func:`subdivision_matrix` takes (Loop and Catmull-Clark: the 2-ring, ``3n + 1`` and ``6n + 1``
    points; the 4-point scheme: 7 points): the control points that determine the limit surface
    over the faces around the centre, which the characteristic map needs. Its spectrum contains
    that of the smaller matrix (the smaller neighbourhood is invariant), plus the eigenvalues of
    the outer points.

    Args:
        scheme, valence, boundary, scheme_options: as :func:`subdivision_matrix`.
        ring: the neighbourhood to analyse (default: as above).
        map_levels: refinement steps for the characteristic-map check.

    Raises:
        OptionError: as :func:`subdivision_matrix`.
    """
    if ring is None:
        ring = local_matrix(scheme, valence, boundary, **scheme_options).ring + 1
    local = local_matrix(scheme, valence, boundary, ring=ring, **scheme_options)
    curve = scheme in curve_schemes()
    if valence is None and not curve:
        quads = quad_scheme(scheme)
        valence = (3 if quads else 4) if boundary else (4 if quads else 6)
    s = local.matrix
    lam, right, left = _eigen(s)
    size = len(lam)
    ones = np.ones(size)
    bounded = bool(np.all(np.abs(lam) <= 1 + 1e-9))
    affine = bool(np.allclose(s @ ones, ones, atol=1e-10))
    v0 = right[:, 0]
    v0 = np.real(v0 / v0[np.argmax(np.abs(v0))])
    unit_simple = bool(
        abs(lam[0] - 1) < 1e-9 and (size == 1 or abs(lam[1]) < 1 - 1e-9) and np.allclose(v0, ones, atol=1e-8)
    )
    cmap = None
    if curve:
        l1 = lam[1] if size > 1 else 0.0
        l2 = abs(lam[2]) if size > 2 else 0.0
        pair = bool(size > 1 and abs(np.imag(l1)) < _TOL and np.real(l1) > _TOL and np.real(l1) > l2 + 1e-7)
        reif = bool(bounded and unit_simple and pair)
        subdominant = (lam[1],) if size > 1 else ()
        if pair:
            cmap = curve_map(scheme, local, np.real(right[:, 1]), lam[1], boundary, map_levels, scheme_options)
    else:
        l1, l2 = (lam[1], lam[2]) if size > 2 else (0.0, 0.0)
        l3 = abs(lam[3]) if size > 3 else 0.0
        real = size > 2 and abs(np.imag(l1)) < _TOL and abs(np.imag(l2)) < _TOL and np.real(l2) > _TOL
        equal = abs(l1 - l2) < 1e-7
        space = _eigenspace(s, [np.real(l1), np.real(l2)]) if real else None
        independent = space is not None and space.shape[1] == 2
        pair = bool(real and (equal or boundary) and np.real(l2) > l3 + 1e-7 and independent)
        reif = bool(bounded and unit_simple and pair)
        subdominant = (lam[1], lam[2]) if size > 2 else ()
        if real and independent:
            cmap = surface_map(scheme, local, space, (lam[1], lam[2]), boundary, map_levels, scheme_options)
    smooth = bool(reif and cmap is not None and cmap.regular and cmap.injective)
    return Analysis(
        scheme=scheme, valence=None if curve else int(valence), boundary=bool(boundary),
        options=dict(scheme_options), local=local, eigenvalues=lam, eigenvectors=right,
        left_eigenvectors=left, bounded=bounded, affine=affine, unit_simple=unit_simple,
        subdominant=subdominant, subdominant_pair=pair, reif=reif, characteristic_map=cmap,
        smooth=smooth, curve=curve,
    )


def _eigen(s: np.ndarray):
    lam, right = np.linalg.eig(s)
    lam_l, left = np.linalg.eig(s.T)
    order = _order(lam)
    lam, right = lam[order], right[:, order]
    # Left eigenvectors in the same order: match each eigenvalue to the nearest left one.
    left = left[:, _order(lam_l)]
    # Defective (Jordan) eigenvalues scatter by ~eps^(1/size) into the complex plane: snap them.
    snap = np.abs(np.imag(lam)) < 1e-5
    lam = np.where(snap, np.real(lam), lam)
    if np.all(snap):
        lam, right, left = np.real(lam), np.real(right), np.real(left)
    return lam, right, left


def _order(lam: np.ndarray) -> np.ndarray:
    mag = np.round(np.abs(lam), 10)
    return np.lexsort((np.round(np.abs(np.imag(lam)), 10), -np.round(np.real(lam), 10), -mag))


def _eigenspace(s: np.ndarray, values) -> np.ndarray | None:
    """A real basis ``[N, d]`` of the (generalised-free) eigenspace of the given real eigenvalues,
    or ``None`` where it is smaller than their number (a Jordan block)."""
    values = sorted(set(np.round(values, 9)))
    cols = []
    for v in values:
        u, sv, vt = np.linalg.svd(s - v * np.eye(len(s)))
        cols.append(vt[sv < 1e-7 * max(1.0, sv[0])].T)
    basis = np.concatenate(cols, axis=1)
    return basis if basis.shape[1] >= 2 else None


def characteristic_map(analysis: Analysis, pair: tuple[int, int] | None = None, levels: int = 3) -> CharacteristicMap:
    """The characteristic map of ``analysis`` from the eigenvectors ``pair`` (default the
    subdominant ones), e.g. ``pair=(3, 4)`` for the next pair; see :class:`CharacteristicMap`."""
    if analysis.curve:
        i = 1 if pair is None else pair[0]
        return curve_map(analysis.scheme, analysis.local, np.real(analysis.eigenvectors[:, i]),
                          analysis.eigenvalues[i], analysis.boundary, levels, analysis.options)
    i, j = (1, 2) if pair is None else pair
    vec = analysis.eigenvectors[:, [i, j]]
    if np.iscomplexobj(vec):
        vec = np.stack([np.real(vec[:, 0]), np.imag(vec[:, 0])], 1) if abs(np.imag(analysis.eigenvalues[i])) > _TOL else np.real(vec)
    return surface_map(analysis.scheme, analysis.local, vec, (analysis.eigenvalues[i], analysis.eigenvalues[j]),
                        analysis.boundary, levels, analysis.options)
