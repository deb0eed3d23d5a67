"""Local subdivision matrices of a scheme: :func:`subdivision_matrix` and :func:`local_matrix`.

The options are checked and the scheme sent to its neighbourhood: a vertex for the primal
surface schemes (run on :func:`~subdiv_jax.neighbourhood.ring_disk`), an ``n``-gon for the
dual ones (:mod:`subdiv_jax.analysis.dual`), the index order around the centre for curves.
"""

from __future__ import annotations

import numpy as np

from ..errors import OptionError
from ..neighbourhood import refine_disk, ring_disk
from ..schemes import SCHEMES
from .dual import dual_matrix
from .neighbourhood import MAX_RING, LocalMatrix, child_start_vertex, faces_among, invariant_block, ring_walk

#: Schemes without a kept central vertex: analysed around an n-gon (:mod:`subdiv_jax.analysis.dual`;
#: the schemes' ``DUAL`` trait).
DUAL_SCHEMES = frozenset(name for name, cls in SCHEMES.items() if cls.DUAL)


def _dual(scheme) -> bool:
    cls = SCHEMES.get(scheme) if isinstance(scheme, str) else None
    return cls is not None and cls.DUAL


def curve_schemes() -> tuple[str, ...]:
    """Names of the curve schemes (``subdiv_jax.curves``), empty if that module is absent."""
    try:
        from .. import curves
    except ImportError:  # pragma: no cover - the curves module ships with the package
        return ()
    return tuple(curves.SCHEMES)


def surface_schemes() -> tuple[str, ...]:
    return tuple(sorted(SCHEMES))


def subdivision_matrix(scheme: str, valence: int | None = None, boundary: bool = False, *, ring: int | None = None,
                       **scheme_options) -> np.ndarray:
    """The local subdivision matrix ``[N, N]`` of a scheme around a vertex of ``valence``.

    Args:
        scheme: a surface scheme of ``sj.plan`` or a curve scheme of ``subdiv_jax.curves``.
        valence: number of edges at the centre (surfaces only; default the regular valence: 6
            for triangles, 4 for quads; with ``boundary=True`` 4 and 3); for a dual scheme the
            number of corners of the central face (default 4).
        boundary: analyse a boundary vertex (surfaces: the centre of a half disk; curves: the
            end of an open curve).
        ring: the neighbourhood ``N_ring`` (curves: ``ring`` points each side); default the ring
            the scheme's stencils need: the smallest invariant one at this valence or, if larger,
            at the regular valence (Loop and Catmull-Clark: 1, the butterfly: 2, the 4-point
            scheme: 2, a 5 x 5 matrix; dual schemes count from 0, the n-gon's corners: Doo-Sabin
            and midedge 0, biquartic 1).
        **scheme_options: the scheme's options (``beta=`` for Loop, ``tension=`` ...).

    Rows and columns follow the neighbourhood numbering of :mod:`subdiv_jax.analysis`; see
    :func:`local_matrix` for that numbering and the neighbourhood itself.

    Raises:
        OptionError: unknown scheme, a valence for a curve scheme, a bad valence, a boundary for
            a dual scheme, a ``ring`` that is not invariant.
    """
    return local_matrix(scheme, valence, boundary, ring=ring, **scheme_options).matrix


def local_matrix(scheme: str, valence: int | None = None, boundary: bool = False, *, ring: int | None = None,
                 **scheme_options) -> LocalMatrix:
    """:func:`subdivision_matrix` with its neighbourhood (:class:`LocalMatrix`)."""
    least = 0 if _dual(scheme) else 1
    if ring is not None and (isinstance(ring, bool) or not isinstance(ring, (int, np.integer)) or ring < least):
        raise OptionError(f"ring must be an integer >= {least}, got {ring!r}")
    if scheme in curve_schemes():
        if valence is not None:
            raise OptionError(f"{scheme!r} is a curve scheme: it takes no valence")
        if ring is None:
            ring = max(_curve_matrix(scheme, b, scheme_options).ring for b in {bool(boundary), False})
        return _curve_matrix(scheme, bool(boundary), scheme_options, ring)
    if scheme not in surface_schemes():
        raise OptionError(
            f"unknown scheme {scheme!r}; surface schemes {list(surface_schemes())}, "
            f"curve schemes {list(curve_schemes())}"
        )
    if _dual(scheme) and boundary:
        raise OptionError(
            f"{scheme!r} is a dual scheme: its analysis is centred on an n-gon, and no boundary "
            "valence survives its steps (after two steps the boundary faces are alike at every valence)"
        )
    quads = quad_scheme(scheme)
    interior = SCHEMES[scheme].REGULAR_VALENCE
    regular = interior // 2 + 1 if boundary else interior  # a regular boundary vertex: half a disk
    n = regular if valence is None else valence
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < (2 if boundary else 3):
        what = "corners of the central face" if _dual(scheme) else (
            f"edges at the {'boundary ' if boundary else ''}centre")
        raise OptionError(f"valence must be an integer >= {2 if boundary else 3} (the number of {what}), got {valence!r}")
    if ring is None:
        found = _surface_matrix(scheme, int(n), bool(boundary), quads, scheme_options)
        need = _regular_ring(scheme, quads, scheme_options)
        if found.ring >= need:
            return found
        ring = need
    return _surface_matrix(scheme, int(n), bool(boundary), quads, scheme_options, ring)


_REGULAR_RING: dict = {}


def _regular_ring(scheme, quads, options) -> int:
    """The smallest invariant ring at the regular interior valence (cached per scheme and options)."""
    key = (scheme, repr(sorted((k, repr(v)) for k, v in options.items())))
    if key not in _REGULAR_RING:
        _REGULAR_RING[key] = _surface_matrix(scheme, SCHEMES[scheme].REGULAR_VALENCE, False, quads, options).ring
    return _REGULAR_RING[key]


def quad_scheme(scheme: str) -> bool:
    arity = SCHEMES[scheme].ARITY
    return arity is None or 4 in arity


def _surface_matrix(scheme, n, boundary, quads, options, ring=None) -> LocalMatrix:
    """The smallest invariant neighbourhood's matrix (``ring=None``) or that of ``N_ring``."""
    if SCHEMES[scheme].DUAL:
        return dual_matrix(scheme, n, options, ring)

    last_error = None
    for steps in (1, 2):
        for k in range(1, MAX_RING + 1) if ring is None else (ring,):
            rings = 2 * k + 2 + 2 * steps
            faces = ring_disk(n, rings, quads, boundary)
            disk = refine_disk(faces, scheme, steps, options)
            s, parent_topo, child_topo = disk.matrix, disk.parent, disk.child
            if child_topo.valence[0] != n:
                raise OptionError(
                    f"{scheme!r} does not keep the centre vertex (its child has valence "
                    f"{int(child_topo.valence[0])}, not {n}): no vertex-centred analysis"
                )
            start = 0 if boundary else child_start_vertex(child_topo, parent_topo, 0)
            if start is None:
                break  # the step turns the neighbourhood: analyse two steps together
            parent, p_layer = ring_walk(parent_topo, 0, 0, k)
            child, c_layer = ring_walk(child_topo, 0, start, k)
            sub, why = invariant_block(s, k, (parent_topo, parent, p_layer), (child_topo, child, c_layer))
            if sub is None:
                last_error = why
                continue  # take a larger neighbourhood
            local_faces = faces_among(parent_topo, parent)
            return LocalMatrix(
                matrix=sub, ring=k, steps=steps, layer=p_layer, faces=local_faces,
                mesh_faces=faces, parent=parent, child=child,
            )
        else:
            break
    what = f"the {ring}-ring is not an invariant neighbourhood" if ring is not None else (
        f"no invariant neighbourhood up to the {MAX_RING}-ring")
    raise OptionError(f"{scheme!r} at valence {n}: {what}" + (f" ({last_error})" if last_error else ""))


def _curve_matrix(scheme, boundary, options, ring=None) -> LocalMatrix:
    from .. import curves

    n_points = 33
    closed = not boundary
    try:
        m = curves.plan(n_points, scheme, 1, closed, **options).matrix().tocsr()
    except TypeError as e:
        raise OptionError(f"curve scheme {scheme!r}: {e}") from None
    c = 0 if boundary else n_points // 2
    for k in range(1, 8) if ring is None else (ring,):
        offs = np.arange(0, k + 1) if boundary else np.arange(-k, k + 1)
        parent = c + offs
        child = 2 * c + offs
        rows = m[child]
        sub = rows[:, parent].toarray()
        if np.allclose(np.abs(rows).sum(axis=1).A1, np.abs(sub).sum(axis=1), atol=1e-12, rtol=0):
            return LocalMatrix(matrix=sub, ring=k, steps=1, layer=np.abs(offs))
    what = f"{ring} points each side are not invariant" if ring is not None else "no invariant neighbourhood up to 7 points each side"
    raise OptionError(f"curve scheme {scheme!r}: {what}")
