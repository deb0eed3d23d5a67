"""Curve subdivision: polylines refined by sparse stencils, compiled on the host, applied on device.

``curves.plan(n_points, scheme, levels, closed)`` builds the level maps of a curve scheme as scipy
matrices (vectorised numpy, no per-point loops) and packs them into
:class:`~subdiv_jax.level_maps.LevelMap`\\ s; the :class:`CurvePlan` applies them to points
``[..., N, D]`` (any dimension ``D``, batch dimensions before ``N``) under ``jit``/``grad``/``vmap``/
``jvp`` by the surface :class:`~subdiv_jax.plan.Plan`'s machinery (:mod:`subdiv_jax.level_maps`).

Schemes (``p`` the points of one level, ``q`` those of the next; indices wrap for closed curves):

* ``two_point``: linear. ``q_2i = p_i``, ``q_2i+1 = (p_i + p_i+1) / 2``.
* ``four_point``: the interpolatory 4-point scheme of Dyn, Levin and Gregory ("A 4-point
  interpolatory subdivision scheme for curve design", CAGD 4 (1987) 257-268). ``q_2i = p_i`` and
  ``q_2i+1 = (1/2 + w)(p_i + p_i+1) - w (p_i-1 + p_i+2)`` with tension ``w`` (default ``1/16``,
  the mask ``(-1, 9, 9, -1)/16``; ``w = 0`` is ``two_point``). The usual C1 range
  ``0 < w < (sqrt(5) - 1)/8`` is quoted from the literature, not enforced: any finite ``w`` works.
* ``chaikin``: corner cutting (Chaikin, "An algorithm for high speed curve generation", Computer
  Graphics and Image Processing 3 (1974) 346-349): segment ``(p_i, p_i+1)`` gives
  ``q_2i = 3/4 p_i + 1/4 p_i+1`` and ``q_2i+1 = 1/4 p_i + 3/4 p_i+1``; the limit is the uniform
  quadratic B-spline of ``p``.
* ``bspline``: uniform cubic B-spline (Lane-Riesenfeld): ``q_2i = (p_i-1 + 6 p_i + p_i+1) / 8``,
  ``q_2i+1 = (p_i + p_i+1) / 2``; the limit point of ``p_i`` is ``(p_i-1 + 4 p_i + p_i+1) / 6``.

Open curves (``closed=False``) use these end rules:

* ``two_point``: nothing special; ``N -> 2N - 1``.
* ``four_point``: the missing neighbour of an end segment is the ghost ``p_-1 = 3 p_0 - 3 p_1 + p_2``
  (quadratic extrapolation, the "cubic ghost" of docs/formulas.md §9.1; ``p_N`` mirrored), so the first
  new point is ``(1/2 - 2w) p_0 + (1/2 + 4w) p_1 - 2w p_2``, which for ``w = 1/16`` is
  ``(3/8, 3/4, -1/8)``: the quadratic through ``p_0, p_1, p_2`` at the midpoint. Chosen over the
  linear ghost ``2 p_0 - p_1`` because it keeps the interior scheme's quadratic precision at the
  ends (quadratic data is refined exactly for ``w = 1/16``), and the local end matrix keeps the
  interior spectrum ``1, 1/2, 1/4, ...`` (the linear ghost gives ``1, 1/2, 1/8, ...``). Endpoints are
  kept, hence interpolated. ``N -> 2N - 1``.
* ``chaikin``: endpoint-interpolating, the clamped quadratic B-spline (knots of multiplicity 3 at
  the ends, docs/formulas.md §9.2, Boehm knot insertion): the first segment emits ``p_0`` and
  ``(p_0 + p_1)/2`` instead of its two cut points, the last one ``(p_N-2 + p_N-1)/2`` and
  ``p_N-1``; the others cut corners as above. The rule is stationary (the refined knot vector is
  again clamped and uniform), so the limit is that clamped B-spline. ``N -> 2N - 2``.
* ``bspline``: endpoints fixed, the OpenSubdiv crease-ending-at-a-corner rule (docs/formulas.md §9.3 (a)):
  ``q_0 = p_0``, ``q_2N-2 = p_N-1``, edge points midpoints, interior vertices ``(1, 6, 1)/8``. This
  is the uniform cubic B-spline with the ghosts ``2 p_0 - p_1`` and ``2 p_N-1 - p_N-2`` (consistent
  under refinement), and the limit interpolates the endpoints. ``N -> 2N - 1``.

Closed curves go ``N -> 2N`` for every scheme. Minimum numbers of points (fewer raise
:class:`~subdiv_jax.errors.VertexCountError`, none :class:`~subdiv_jax.errors.EmptyMeshError`):

============  ======  ====
scheme        closed  open
============  ======  ====
two_point     3       2
four_point    4       3
chaikin       3       3
bspline       3       2
============  ======  ====

(a closed curve is a polygon; the closed 4-point mask needs four distinct points; the open
4-point ghost needs ``p_0, p_1, p_2``; open Chaikin needs distinct first and last segments.)

Output order follows the curve: ``q_2i`` is the point made at (or, for Chaikin, near the start
of) old point ``i`` and ``q_2i+1`` the point of segment ``(i, i+1)``, so old point ``i`` of a primal
scheme sits at index ``2^k i`` after ``k`` levels.

Learnable tension: ``plan(n, "four_point", k, learnable_tension=True)`` keeps ``w`` in
``plan.params["tension"]`` (shape ``[1]``); since the 4-point weights are affine in ``w``, each level
is ``q = A p + w (B p)`` (``A`` the ``two_point`` map, ``B`` the tension stencil of the new points,
added to the odd rows), and ``plan(points, tension=jnp.array([w]))`` is differentiable in ``w``
(level-by-level evaluation only).
"""

from __future__ import annotations

from dataclasses import dataclass

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp
from jaxtyping import Array, Float

from .errors import EmptyMeshError, OptionError, VertexCountError
from .host_levels import HostLevels, HostTerm, compose, csr, host_maps
from .level_maps import LevelMap, apply, packed_level
from .mesh import check_vertices
from .parameters import override_parameters
from .precision import weight_dtype
from .stencil import Stencil

SCHEMES = ("two_point", "four_point", "chaikin", "bspline")
EVALUATIONS = ("levels", "factorised")
DEFAULT_TENSION = 1.0 / 16.0
# (closed, open) minimum numbers of control points (see the module docstring).
MIN_POINTS = {"two_point": (3, 2), "four_point": (4, 3), "chaikin": (3, 3), "bspline": (3, 2)}


def count(scheme: str, n: int, closed: bool) -> int:
    """Number of points after one level of ``scheme`` on ``n`` points."""
    if closed:
        return 2 * n
    return 2 * n - 2 if scheme == "chaikin" else 2 * n - 1


# ---------------------------------------------------------------- host rules


def _coo(parts, shape) -> sp.csr_matrix:
    rows, cols, weights = (np.concatenate(x) for x in zip(*parts))
    return csr(rows, cols, weights.astype(np.float64), shape)


def _entries(rows, cols, weight):
    rows = np.asarray(rows, np.int64)
    return rows, np.asarray(cols, np.int64), np.broadcast_to(np.asarray(weight, np.float64), rows.shape)


def _two_point(n, closed):
    i = np.arange(n)
    s = np.arange(n if closed else n - 1)
    return [
        _entries(2 * i, i, 1.0),
        _entries(2 * s + 1, s, 0.5),
        _entries(2 * s + 1, (s + 1) % n, 0.5),
    ]


def _tension_part(n, closed) -> sp.csr_matrix:
    """``B`` with ``q_odd = A p + w B p``: ``[n_new, n]``, rows the new points in order."""
    s = np.arange(n if closed else n - 1)
    rows = np.repeat(s, 4)
    cols = (s[:, None] + np.arange(-1, 3)).reshape(-1)
    weights = np.tile([-1.0, 1.0, 1.0, -1.0], len(s))
    if closed:
        return _coo([(rows, cols % n, weights)], (len(s), n))
    # Ghosts p_-1 = 3 p_0 - 3 p_1 + p_2 and p_n = 3 p_n-1 - 3 p_n-2 + p_n-3 (quadratic extrapolation).
    low, high = cols < 0, cols >= n
    inside = ~(low | high)
    ghost = np.array([3.0, -3.0, 1.0])
    parts = [(rows[inside], cols[inside], weights[inside])]
    for mask, base in ((low, np.array([0, 1, 2])), (high, np.array([n - 1, n - 2, n - 3]))):
        k = int(mask.sum())
        parts.append((np.repeat(rows[mask], 3), np.tile(base, k), np.repeat(weights[mask], 3) * np.tile(ghost, k)))
    return _coo(parts, (len(s), n))


def _odd_rows(b: sp.csr_matrix, n_out: int) -> sp.csr_matrix:
    """Place the rows of ``b`` (the new points) at the odd rows of an ``[n_out, n]`` matrix."""
    coo = b.tocoo()
    return sp.csr_matrix((coo.data, (2 * coo.row + 1, coo.col)), shape=(n_out, b.shape[1]))


def _chaikin(n, closed):
    s = np.arange(n if closed else n - 1)
    t = (s + 1) % n
    parts = [
        _entries(2 * s, s, 0.75),
        _entries(2 * s, t, 0.25),
        _entries(2 * s + 1, s, 0.25),
        _entries(2 * s + 1, t, 0.75),
    ]
    if closed:
        return parts
    # Clamped quadratic B-spline: the end segments emit the endpoint and the midpoint.
    rows, cols, w = (np.concatenate(x) for x in zip(*parts))
    last = 2 * (n - 1) - 1
    keep = ~np.isin(rows, [0, 1, last - 1, last])
    return [
        (rows[keep], cols[keep], w[keep]),
        _entries([0, 1, 1, last - 1, last - 1, last], [0, 0, 1, n - 2, n - 1, n - 1], [1, 0.5, 0.5, 0.5, 0.5, 1]),
    ]


def _bspline(n, closed):
    i = np.arange(n) if closed else np.arange(1, n - 1)
    parts = [
        _entries(2 * i, (i - 1) % n, 0.125),
        _entries(2 * i, i, 0.75),
        _entries(2 * i, (i + 1) % n, 0.125),
    ]
    if not closed:
        parts.append(_entries([0, 2 * n - 2], [0, n - 1], 1.0))
    s = np.arange(n if closed else n - 1)
    return parts + [_entries(2 * s + 1, s, 0.5), _entries(2 * s + 1, (s + 1) % n, 0.5)]


def level_matrices(scheme: str, n: int, closed: bool) -> tuple[sp.csr_matrix, sp.csr_matrix | None]:
    """One level on ``n`` points: ``(A, B)`` with the map ``A + w B`` (``B`` the 4-point tension
    part ``[n_new, n]`` for the odd rows, ``None`` for the other schemes)."""
    shape = (count(scheme, n, closed), n)
    if scheme in ("two_point", "four_point"):
        a = _coo(_two_point(n, closed), shape)
        return a, (_tension_part(n, closed) if scheme == "four_point" else None)
    rules = _chaikin if scheme == "chaikin" else _bspline
    return _coo(rules(n, closed), shape), None


# ---------------------------------------------------------------- device plan


@dataclass(frozen=True, eq=False)
class CurveInfo:
    """Static, host-side description of a curve plan (frozen). Equal infos compile to the same
    program.

    Attributes:
        counts: points at levels ``0..k``.
        tension: the 4-point tension baked into (or initialising) the weights, else ``None``.
        host_levels: the levels' host matrices (:data:`~subdiv_jax.host_levels.HostLevels`; a
            learnable tension is a term on the odd rows).
    """

    scheme: str
    levels: int
    closed: bool
    counts: tuple[int, ...]
    tension: float | None
    learnable: bool
    evaluation: str
    host_levels: HostLevels

    @property
    def key(self) -> tuple:
        return (self.scheme, self.levels, self.closed, self.learnable, self.evaluation, self.counts[0])

    def __eq__(self, other):
        return isinstance(other, CurveInfo) and self.key == other.key

    def __hash__(self):
        return hash(self.key)

    def __repr__(self):
        kind = "closed" if self.closed else "open"
        return f"CurveInfo(scheme={self.scheme!r}, {kind}, levels={self.levels}, {self.counts[0]} -> {self.counts[-1]} points)"


class CurvePlan(eqx.Module):
    """A curve subdivision operator from control points ``[..., N, D]`` to ``[..., N', D]``.

    With ``learnable_tension=True`` the 4-point tension lives in ``plan.params["tension"]`` and
    ``plan(points, tension=jnp.array([w]))`` differentiates with respect to it.
    """

    level_maps: tuple[LevelMap, ...]
    composed: Stencil | None
    params: dict[str, Float[Array, " 1"]]
    info: CurveInfo = eqx.field(static=True)

    def __call__(self, points: Float[Array, "*batch n d"], **params: Array) -> Float[Array, "*batch m d"]:
        points = jnp.asarray(points)
        if not jnp.issubdtype(points.dtype, jnp.floating):
            points = points.astype(jnp.result_type(float))
        if points.ndim < 2 or points.shape[-2] != self.n_in:
            raise VertexCountError(
                f"this curve plan takes points of shape [..., {self.n_in}, D], got shape {tuple(points.shape)}"
            )
        return apply(self.level_maps, self.composed, points, self._parameters(params))

    def _parameters(self, given: dict) -> dict:
        return override_parameters(self.params, given, "curve plan")

    @property
    def scheme(self) -> str:
        return self.info.scheme

    @property
    def levels(self) -> int:
        return self.info.levels

    @property
    def closed(self) -> bool:
        return self.info.closed

    @property
    def counts(self) -> tuple[int, ...]:
        """Number of points at levels ``0..levels``."""
        return self.info.counts

    @property
    def n_in(self) -> int:
        """Number of control points."""
        return self.info.counts[0]

    @property
    def n_out(self) -> int:
        """Number of refined points."""
        return self.info.counts[-1]

    @property
    def tension(self) -> float | None:
        """The 4-point tension the plan was built with, the initial ``params["tension"]`` when it
        is learnable (``None`` for other schemes)."""
        return self.info.tension

    def matrix(self, **params) -> sp.csr_matrix:
        """The composed map from control to refined points as a scipy CSR matrix ``[N', N]``
        (with the plan's tension, or the one given for a learnable tension)."""
        values = {k: np.asarray(v, dtype=np.float64) for k, v in self._parameters(params).items()}
        return compose(host_maps(self.info.host_levels, values), self.n_in)


def plan(
    n_points: int,
    scheme: str = "four_point",
    levels: int = 1,
    closed: bool = True,
    *,
    tension: float | None = None,
    learnable_tension: bool = False,
    dtype=None,
    evaluation: str = "levels",
) -> CurvePlan:
    """Compile ``levels`` steps of a curve scheme on ``n_points`` control points.

    Args:
        n_points: number of control points ``N``.
        scheme: ``"two_point"``, ``"four_point"``, ``"chaikin"`` or ``"bspline"``.
        levels: number of refinement steps (0 gives the identity).
        closed: closed polygon (indices wrap) or open polyline (end rules in the module docstring).
        tension: the 4-point tension ``w``, a finite real number (default ``1/16``); only for
            ``four_point``.
        learnable_tension: keep ``w`` as ``plan.params["tension"]`` (``four_point``, ``"levels"``).
        dtype: weight dtype (default float32, float64 when ``jax_enable_x64`` is on).
        evaluation: ``"levels"`` (one stencil per level) or ``"factorised"`` (one stencil to the
            last level).

    Raises:
        OptionError: unknown scheme or evaluation, bad levels/closed/tension.
        EmptyMeshError: no points.
        VertexCountError: fewer points than the scheme needs (table in the module docstring).
    """
    if scheme not in SCHEMES:
        raise OptionError(f"unknown curve scheme {scheme!r}; choose from {sorted(SCHEMES)}")
    if not isinstance(levels, (int, np.integer)) or isinstance(levels, bool) or levels < 0:
        raise OptionError(f"levels must be a non-negative integer, got {levels!r}")
    if not isinstance(closed, (bool, np.bool_)):
        raise OptionError(f"closed must be True or False, got {closed!r}")
    if evaluation not in EVALUATIONS:
        raise OptionError(f"evaluation must be one of {EVALUATIONS}, got {evaluation!r}")
    if not isinstance(n_points, (int, np.integer)) or isinstance(n_points, bool):
        raise OptionError(f"n_points must be an integer, got {n_points!r}")
    if not isinstance(learnable_tension, (bool, np.bool_)):
        raise OptionError(f"learnable_tension must be True or False, got {learnable_tension!r}")
    if scheme != "four_point" and (tension is not None or learnable_tension):
        raise OptionError(f"tension is an option of four_point only, not of {scheme!r}")
    if tension is None:
        tension = DEFAULT_TENSION if scheme == "four_point" else None
    else:
        tension = _real_number(tension, "tension")
    if learnable_tension and evaluation == "factorised":
        raise OptionError("learnable_tension needs evaluation='levels' (the factorised map is not affine in it)")
    closed, n_points, levels = bool(closed), int(n_points), int(levels)
    if n_points <= 0:
        raise EmptyMeshError(f"a curve needs control points, got n_points={n_points}")
    need = MIN_POINTS[scheme][0 if closed else 1]
    if n_points < need:
        kind = "closed" if closed else "open"
        raise VertexCountError(f"{scheme} on a {kind} curve needs at least {need} points, got {n_points}")

    dtype = weight_dtype(dtype)
    w = tension
    counts, host_levels = [n_points], []
    for _ in range(levels):
        n = counts[-1]
        a, b = level_matrices(scheme, n, closed)
        counts.append(a.shape[0])
        if b is not None and learnable_tension:  # w (B p) on the odd rows, one w for all
            host_levels.append((a, [HostTerm("tension", b, None, (1, 2))]))
        else:
            host_levels.append((a if b is None else (a + w * _odd_rows(b, a.shape[0])).tocsr(), []))
    info = CurveInfo(
        scheme=scheme, levels=levels, closed=closed, counts=tuple(counts), tension=w,
        learnable=bool(learnable_tension), evaluation=evaluation, host_levels=host_levels,
    )
    params = {"tension": jnp.asarray([w], dtype=dtype)} if learnable_tension else {}
    if evaluation == "factorised" and host_levels:
        composed = Stencil.factorised([base for base, _ in host_levels], dtype=dtype)
        return CurvePlan(level_maps=(), composed=composed, params=params, info=info)
    maps = tuple(packed_level(base, terms, dtype)() for base, terms in host_levels)
    return CurvePlan(level_maps=maps, composed=None, params=params, info=info)


def _real_number(value, name: str) -> float:
    """A finite real scalar (Python or numpy number, 0-d array) as a float, else OptionError."""
    bad = OptionError(f"{name} must be a finite real number, got {value!r}")
    if isinstance(value, (str, bytes, bool, np.bool_)) or np.ndim(value) != 0:
        raise bad
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise bad from None
    if not np.isfinite(out) or np.iscomplexobj(value):
        raise bad
    return out


def subdivide(points, scheme: str = "four_point", levels: int = 1, closed: bool = True, **options):
    """Refine a curve ``[..., N, D]`` once; a JAX array stays a JAX array (and differentiable),
    anything else comes back as numpy. ``options`` are those of :func:`plan`.

    Raises:
        NonFiniteError: NaN or infinite coordinates (checked for concrete inputs).
        SubdivError: too few points, unknown scheme or option.
    """
    is_jax = isinstance(points, jax.Array)
    if np.ndim(points) < 2:
        raise VertexCountError(f"points must have shape [..., N, D], got shape {np.shape(points)}")
    if not isinstance(points, jax.core.Tracer):
        check_vertices(np.asarray(points), what="points")
    try:
        p = plan(np.shape(points)[-2], scheme, levels, closed, **options)
    except TypeError as e:
        raise OptionError(f"curve subdivision: {e}") from None
    refined = p(points)
    return refined if is_jax else np.asarray(refined)
