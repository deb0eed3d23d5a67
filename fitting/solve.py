"""The solver: an outer loop that updates footpoints around an optimistix solve.

One **outer iteration** at a fixed subdivision level:

1. evaluate the refined surface ``R = S x`` (``S = plan.matrix()``, on the host);
2. on the host, find the footpoints of the scan points on ``R`` (:mod:`fitting.correspond`: k-d
   tree candidates, exact point-triangle projection) and, for every refined vertex, its closest
   point on the scan mesh (or its nearest scan point for a point cloud), then the robust (IRLS)
   weights;
3. minimise the energy of :mod:`fitting.losses` with those correspondences frozen:

   * ``solver="gauss_newton"`` or ``"levenberg_marquardt"``: ``optx.least_squares`` with
     ``optx.GaussNewton`` / ``optx.LevenbergMarquardt``, whose linear solves are matrix-free:
     :class:`BlockJacobiNormalCG`, conjugate gradients (``lineax.CG``) on the normal equations
     ``J^T J d = J^T r`` where ``J`` is only ever applied (``jax.linearize`` of the residuals and
     its transpose: the plan's stencils forward and backward), preconditioned by the inverse of an
     approximation of the 3 x 3 blocks of the diagonal of ``J^T J`` computed on the host;
   * ``solver="bfgs"``: ``optx.BFGS`` on the robust objective itself (:func:`fitting.losses.energy`:
     ``rho`` instead of reweighting), for losses that are not sums of squares. BFGS keeps a dense
     ``3N x 3N`` inverse Hessian, so cages above :data:`BFGS_MAX_VERTICES` vertices use
     ``optx.LBFGS``;
   * ``solver="direct"`` (the default of :class:`fitting.FitOptions`): the frozen energy is a
     quadratic in the cage, minimised exactly by one sparse direct solve of its normal
     equations on the host (:mod:`fitting.direct`).

   Every optimistix result code is looked at: ``successful`` and ``max_steps_reached`` (the inner
   solve is an inexact step of the outer loop, so running out of inner steps is expected) are
   recorded in the history; any other code raises :class:`~fitting.errors.SolverError` with
   optimistix's message. Nothing is swallowed.

The loop stops when the plain (unweighted) energy changes by less than ``tol`` (relative)
between outer iterations, after ``max_iterations``, or when the wall-time budget ``deadline`` has passed (the
history says which).

The fit runs in float64 whatever ``jax_enable_x64`` says (conjugate gradients on normal equations
need it); the caller's setting is restored afterwards.
"""

from __future__ import annotations

import contextlib
import functools
import time
from dataclasses import dataclass

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx

from subdiv_jax.stencil import Stencil

from . import direct, losses
from .correspond import ClosestPoints, face_normals
from .errors import SolverError
from .threads import pool

SOLVERS = ("gauss_newton", "levenberg_marquardt", "bfgs", "direct")
#: Above this many cage vertices ``solver="bfgs"`` uses L-BFGS (dense BFGS needs (3N)^2 floats).
BFGS_MAX_VERTICES = 1500


@dataclass(frozen=True)
class SolverSettings:
    """Static settings of the inner solve (one compiled program per value and problem size)."""

    solver: str = "gauss_newton"
    max_steps: int = 8  # optimistix steps per outer iteration
    # optimistix's Cauchy termination, per cage coordinate and on the residuals. The cage is in
    # units of the scan's diagonal: steps below 1e-5 of it are noise, and a smaller atol makes
    # the solve crawl along the directions where the energy is flat (tangential sliding).
    rtol: float = 1e-3
    atol: float = 1e-5
    cg_tol: float = 1e-3  # conjugate gradients stop at this fraction of the first right-hand side
    cg_max_steps: int = 200


@dataclass(frozen=True)
class LoopSettings:
    """Settings of the outer loop: the fields of :class:`fitting.FitOptions` of the same names
    (their meaning and defaults are there), with ``max_iterations`` of the level being fitted."""

    tangent_weight: float
    s2t_weight: float
    s2t_point_weight: float
    fairness: float
    fairness_of: str
    robust: str
    robust_scale: float | None
    max_iterations: int
    tol: float
    search: str
    candidates: int | None


class BlockJacobiNormalCG(lx.AbstractLinearSolver):
    """Least squares ``min |A d - b|`` by conjugate gradients on ``A^T A d = A^T b``, matrix-free
    (``A`` is only applied, through its linearisation and transpose), with the block-diagonal
    preconditioner ``blocks`` (``[N, 3, 3]``, an approximate inverse of the 3 x 3 diagonal blocks
    of ``A^T A`` for an unknown of shape ``[N, 3]``).

    ``lineax.Normal(lineax.CG(...))`` does the same without a preconditioner; optimistix's
    Gauss-Newton and Levenberg-Marquardt pass no options to their linear solver, so the
    preconditioner travels in the solver itself.
    """

    cg: lx.CG
    blocks: jax.Array

    def init(self, operator, options):
        del options
        lin = lx.linearise(operator)
        normal = lx.TaggedLinearOperator(lin.transpose() @ lin, lx.positive_semidefinite_tag)
        return self.cg.init(normal, {}), lin.transpose()

    def compute(self, state, vector, options):
        del options
        cg_state, lin_t = state
        rhs = lin_t.mv(vector)
        blocks = self.blocks
        pre = lx.FunctionLinearOperator(
            lambda v: jnp.einsum("nij,nj->ni", blocks, v),
            jax.eval_shape(lambda: rhs),
            lx.positive_semidefinite_tag,
        )
        return self.cg.compute(cg_state, rhs, {"preconditioner": pre})

    def transpose(self, state, options):
        raise NotImplementedError("BlockJacobiNormalCG is not differentiated through")

    def conj(self, state, options):
        raise NotImplementedError("BlockJacobiNormalCG is not differentiated through")

    def assume_full_rank(self):
        return True


@eqx.filter_jit
def _least_squares(x0, terms, blocks, cg_atol, settings: SolverSettings):
    # The conjugate-gradient tolerance is absolute (``cg_atol``, a fraction of the first
    # right-hand side J^T r(x0), computed on the host), so that the later, small Gauss-Newton
    # corrections cost few iterations.
    cg = lx.CG(rtol=0.0, atol=cg_atol, max_steps=settings.cg_max_steps, stabilise_every=None)
    linear = BlockJacobiNormalCG(cg, blocks)
    if settings.solver == "gauss_newton":
        solver = optx.GaussNewton(rtol=settings.rtol, atol=settings.atol, linear_solver=linear)
    else:
        solver = optx.LevenbergMarquardt(rtol=settings.rtol, atol=settings.atol, linear_solver=linear)
    sol = optx.least_squares(
        losses.residuals, solver, x0, args=terms, max_steps=settings.max_steps, throw=False
    )
    return sol.value, sol.result, sol.stats["num_steps"]


@eqx.filter_jit
def _minimise(x0, args, settings: SolverSettings, limited: bool):
    if limited:
        solver = optx.LBFGS(rtol=settings.rtol, atol=settings.atol)
    else:
        solver = optx.BFGS(rtol=settings.rtol, atol=settings.atol)
    sol = optx.minimise(losses.energy, solver, x0, args=args, max_steps=settings.max_steps * 8, throw=False)
    return sol.value, sol.result, sol.stats["num_steps"]


@dataclass
class Problem:
    """A level's fixed data: the plan, the cage faces and the scan (normalised coordinates)."""

    plan: object
    cage_faces: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    tree: object  # cKDTree of points
    scan_index: object = None  # ClosestPoints of the scan mesh (surface-to-scan onto the mesh)

    def __post_init__(self):
        self.refined_faces = _triangle_rows(self.plan)
        if self.refined_faces is None:
            self.refined_faces = np.asarray(self.plan.faces, dtype=np.int64)
        if self.refined_faces.shape[1] != 3 or np.any(self.refined_faces < 0):
            from .targets import triangulate

            self.refined_faces = triangulate(self.refined_faces)
        n = self.plan.n_in
        lap = losses.uniform_laplacian(self.cage_faces, n)
        self.laplacian = Stencil.from_scipy(lap, dtype=jnp.float64)
        self.lap_diag = np.asarray(lap.multiply(lap).sum(axis=0)).ravel()  # diag(L^T L)
        if self.scan_index is not None:
            self.scan_normals = face_normals(self.scan_index.vertices, self.scan_index.triangles)
        self.s = self.plan.matrix().tocsr()  # [NR, N]
        self.lap_t_lap = (lap.T @ lap).tocsr()

    @functools.cached_property
    def s_t(self):
        """``[N, NR]`` CSR ``S^T`` (the optimistix solvers' gradient; the direct solve reads
        ``s.T`` and never builds it)."""
        return self.s.T.tocsr()

    @functools.cached_property
    def s_squared_t(self):
        """``[N, NR]`` the squares of ``S^T``'s entries (the optimistix solvers' preconditioner)."""
        return self.s.multiply(self.s).T.tocsr()


def _triangle_rows(plan) -> np.ndarray | None:
    """``[F, 3] int64`` a read-only view of the plan's own refined triangles (not a copy), or
    ``None`` where it has none on the host or they are not all triangles."""
    faces = plan.info.faces
    if faces is None or faces[-1].uniform_arity() != 3:
        return None
    rows = faces[-1].corners.reshape(-1, 3)
    rows.flags.writeable = False
    return rows if rows.dtype == np.int64 else None


def correspondences(problem: Problem, x: np.ndarray, search: str, candidates: int | None, previous=None):
    """Footpoints of the scan on the refined surface of ``x`` (by ``search``, or the best of
    ``candidates`` triangles: :class:`fitting.FitOptions`), and nearest scan points of the
    refined vertices (by ``search``). ``previous``: an earlier round's ``face [M]``, whose
    triangles on this surface bound the search and whose projections are kept where they win
    again (the same footpoints, found sooner). Returns a dict of host arrays."""
    refined = problem.s @ x  # on the host: the direct solve then compiles no program at all
    faces = problem.refined_faces
    # The two searches are independent; their numpy parts overlap on the pool, fcpw's queries
    # (search="bvh") do not (fcpw holds the GIL), libigl's ("exact") neither.
    scan_side = None
    if problem.scan_index is not None:
        scan_side = pool().submit(problem.scan_index.query, refined, search=search)
    index = ClosestPoints(refined, faces, k=candidates or 1)
    before = previous if search == "bvh" and not candidates else None
    fp = index.query(problem.points, search="candidates" if candidates else search, previous=before)
    onto_scan = None if scan_side is None else scan_side.result()
    d = problem.points - fp.points
    dist = np.linalg.norm(d, axis=1)
    on_surface = dist <= 1e-12
    normal = d / np.where(on_surface, 1.0, dist)[:, None]
    if on_surface.any():  # no distance direction: the triangle's normal
        normal[on_surface] = face_normals(refined, faces[fp.face[on_surface]])
    if problem.scan_index is not None:
        # exact closest points on the scan mesh, the plane normal to the distance direction
        near = onto_scan.points
        e = refined - near
        en = np.linalg.norm(e, axis=1)
        flat = en <= 1e-12
        near_normal = np.where(
            flat[:, None], problem.scan_normals[onto_scan.face], e / np.where(flat, 1.0, en)[:, None]
        )
    else:
        _, j = problem.tree.query(refined, workers=-1)
        near = problem.points[j]
        near_normal = problem.normals[j]
    plane = np.einsum("ij,ij->i", near_normal, refined - near)
    return dict(
        refined=refined,
        face=fp.face,
        tri=faces[fp.face],
        bary=fp.bary,
        normal=normal,
        dist=dist,
        near=near,
        near_normal=near_normal,
        plane=plane,
    )


@dataclass(frozen=True)
class RowWeights:
    """The weights of one outer iteration's rows (``[M]`` scan points, ``[K]`` refined vertices),
    already divided by the counts: the energy is ``sum w_plane (n . d)^2 + w_point |d|^2 +
    u_plane (m . e)^2 + u_point |e|^2 + fair |L (x - x_ref)|^2`` (:mod:`fitting.losses`)."""

    w_plane: np.ndarray
    w_point: np.ndarray
    u_plane: np.ndarray
    u_point: np.ndarray
    fair: float
    x_ref: np.ndarray
    robust: tuple  # the distance scales (scan, surface) of the robust loss
    parts: dict  # the plain energy's terms at x


def row_weights(problem: Problem, x: np.ndarray, c: dict, loop: LoopSettings, *, irls: bool = True) -> RowWeights:
    """The :class:`RowWeights` of the correspondences ``c`` at ``x``: the robust (IRLS) weights
    of the distances unless ``irls=False`` (BFGS, which applies ``rho`` itself)."""
    m = len(problem.points)
    k = len(c["refined"])
    cs = cu = 1.0
    w = np.ones(m)
    u = np.ones(k)
    if loop.robust != "l2":
        cs = losses.robust_scale(c["dist"]) if loop.robust_scale is None else loop.robust_scale
        cu = losses.robust_scale(c["plane"]) if loop.robust_scale is None else loop.robust_scale
        if irls:
            w = losses.robust_weights(c["dist"], loop.robust, cs)
            u = losses.robust_weights(c["plane"], loop.robust, cu)
    # The plain (unweighted) energy at x with these correspondences: what the stopping rule
    # compares between outer iterations (the robust weights change between iterations).
    parts = dict(
        scan_to_surface=float(np.mean((1.0 + loop.tangent_weight) * c["dist"] ** 2)),
        surface_to_scan=float(loop.s2t_weight * np.mean(c["plane"] ** 2)),
    )
    return RowWeights(
        w_plane=w / m,
        w_point=w * loop.tangent_weight / m,
        u_plane=u * loop.s2t_weight / k,
        u_point=u * loop.s2t_point_weight * loop.s2t_weight / k,
        fair=loop.fairness / len(x),
        x_ref=x if loop.fairness_of == "displacement" else np.zeros_like(x),
        robust=(cs, cu),
        parts=parts,
    )


def build_terms(problem: Problem, x: np.ndarray, c: dict, loop: LoopSettings, *, irls: bool = True):
    """Weights, the preconditioner and :class:`~fitting.losses.Terms` for one outer iteration.

    Returns ``(terms, blocks, parts, robust, cg_atol)``: ``blocks`` the preconditioner, ``parts``
    the energy's terms at ``x``, ``robust`` the distance scales ``(scan, surface)`` of the robust
    loss, ``cg_atol`` the conjugate-gradient tolerance. ``irls`` as in :func:`row_weights`.
    """
    rw = row_weights(problem, x, c, loop, irls=irls)
    w_plane, w_point, u_plane, u_point, fair, x_ref = rw.w_plane, rw.w_point, rw.u_plane, rw.u_point, rw.fair, rw.x_ref
    m, k, n = len(problem.points), len(c["refined"]), len(x)
    # Block-Jacobi preconditioner: J^T J ~ sum over refined vertices v of S[v, i]^2 G_v, with G_v
    # the 3 x 3 Gauss-Newton matrix of the rows that touch v (footpoints spread by barycentric
    # weight: an upper bound of the true diagonal block by convexity).
    nn = c["normal"]
    h = w_plane[:, None, None] * nn[:, :, None] * nn[:, None, :] + w_point[:, None, None] * np.eye(3)
    g = np.zeros((k, 9))
    flat = h.reshape(m, 9)
    tri = c["tri"].reshape(-1)
    bw = c["bary"].reshape(-1)
    for comp in range(9):
        g[:, comp] = np.bincount(tri, weights=bw * np.repeat(flat[:, comp], 3), minlength=k)
    mm = c["near_normal"]
    g += (u_plane[:, None, None] * mm[:, :, None] * mm[:, None, :] + u_point[:, None, None] * np.eye(3)).reshape(k, 9)
    diag = (problem.s_squared_t @ g).reshape(n, 3, 3) + (fair * problem.lap_diag)[:, None, None] * np.eye(3)
    tr = np.trace(diag, axis1=1, axis2=2) / 3.0
    scale = 1.0 / max(float(np.mean(tr)), 1e-300)  # makes J^T J about unit-diagonal
    ridge = 1e-9 * np.maximum(tr, np.max(tr) * 1e-6)
    blocks = np.linalg.inv(scale * (diag + ridge[:, None, None] * np.eye(3)))
    # J^T r at x on the host (scipy), for the conjugate-gradient tolerance: the data rows pulled
    # back to the refined vertices, then through S^T.
    d = -(c["dist"])[:, None] * nn  # q - p
    pull = (w_plane * np.einsum("ij,ij->i", nn, d))[:, None] * nn + w_point[:, None] * d
    back = np.zeros((k, 3))
    for comp in range(3):
        back[:, comp] = np.bincount(tri, weights=bw * np.repeat(pull[:, comp], 3), minlength=k)
    back += (u_plane * c["plane"])[:, None] * mm + u_point[:, None] * (c["refined"] - c["near"])
    grad = scale * (problem.s_t @ back)
    if loop.fairness_of == "shape":
        grad += scale * fair * (problem.lap_t_lap @ x)
    cg_atol = float(np.max(np.abs(grad))) * 1e-3 + 1e-30
    sq = np.sqrt
    terms = losses.Terms(
        plan=problem.plan,
        tri=jnp.asarray(c["tri"], dtype=jnp.int32),
        bary=jnp.asarray(c["bary"]),
        points=jnp.asarray(problem.points),
        normal=jnp.asarray(nn),
        s_plane=jnp.asarray(sq(scale * w_plane)),
        s_point=jnp.asarray(sq(scale * w_point)),
        near=jnp.asarray(c["near"]),
        near_normal=jnp.asarray(mm),
        u_plane=jnp.asarray(sq(scale * u_plane)),
        u_point=jnp.asarray(sq(scale * u_point)),
        laplacian=problem.laplacian,
        x_ref=jnp.asarray(x_ref),
        s_fair=jnp.asarray(sq(scale * fair)),
    )
    return terms, jnp.asarray(blocks), rw.parts, rw.robust, cg_atol


def inner_solve(x: np.ndarray, terms, blocks, settings: SolverSettings, loop: LoopSettings, robust,
                cg_atol: float = 0.0):
    """One optimistix solve with frozen correspondences. Returns ``(x, result name, steps)``;
    raises :class:`SolverError` on a failure (see :func:`check_result`)."""
    x0 = jnp.asarray(x)
    if settings.solver == "bfgs":
        cs, cu = robust
        # rho's scale in residual units: the distance scale times each row's sqrt-weight.
        args = (terms, loop.robust, terms.s_plane * cs, terms.u_plane * cu)
        value, result, steps = _minimise(x0, args, settings, len(x) > BFGS_MAX_VERTICES)
    else:
        value, result, steps = _least_squares(x0, terms, blocks, jnp.asarray(cg_atol), settings)
    check_result(result)
    return np.asarray(value, dtype=np.float64), result_name(result), int(steps)


#: Result codes that end an inner solve normally: the inner solve is one inexact step of the outer
#: loop, so running out of optimistix steps (or of conjugate-gradient steps inside one) is expected.
ACCEPTED_RESULTS = ("successful", "max_steps_reached", "nonlinear_max_steps_reached")


def result_name(result) -> str:
    """Name of an optimistix result code (``successful``, ``nonlinear_divergence``, ...)."""
    for name, item in optx.RESULTS._name_to_item.items():
        if bool(result == item):
            return name
    return "unknown"


def check_result(result) -> None:
    """Raise :class:`SolverError` unless ``result`` is one of :data:`ACCEPTED_RESULTS`."""
    name = result_name(result)
    if name not in ACCEPTED_RESULTS:
        message = " ".join(str(optx.RESULTS[result]).split()) if name != "unknown" else ""
        raise SolverError(f"the optimistix solve failed ({name}): {message}".rstrip(": "))


def solve_level(problem: Problem, x: np.ndarray, settings: SolverSettings, loop: LoopSettings, *,
                level: int, deadline: float | None = None, progress=None, history=None, energies=None):
    """Outer iterations at one level (see the module docstring). Returns ``(x, stop_reason)``;
    appends one record per outer iteration to ``history`` and, if ``energies`` is a list, the
    energy ``mean d_scan^2 + s2t_weight * mean d_surface^2`` on the refined surface before the
    first and after every outer iteration (the same measure as :mod:`fitting.lifted`'s)."""
    history = [] if history is None else history
    previous = None
    reason = "max_iterations"
    exact = direct.DirectSolver(problem) if settings.solver == "direct" else None
    c = None
    for it in range(loop.max_iterations):
        start = time.perf_counter()
        last, c = (None if c is None else c["face"]), None  # the last round's arrays freed before the search
        c = correspondences(problem, x, loop.search, loop.candidates, last)
        if settings.solver == "direct":
            weights = row_weights(problem, x, c, loop)
            parts = weights.parts
        else:
            terms, blocks, parts, robust, cg_atol = build_terms(problem, x, c, loop, irls=settings.solver != "bfgs")
        loss = parts["scan_to_surface"] + parts["surface_to_scan"]
        rms = float(np.sqrt(np.mean(c["dist"] ** 2)))
        if energies is not None:
            energies.append(measured_energy(c, loop.s2t_weight))
        if previous is not None and abs(previous - loss) <= loop.tol * previous:
            reason = "converged"
            _record(history, progress, level, it, loss, rms, c, "not run (converged)", 0, start)
            break
        previous = loss
        if settings.solver == "direct":
            x, result, steps = exact.minimiser(c, weights), "direct", 1
        else:
            x, result, steps = inner_solve(x, terms, blocks, settings, loop, robust, cg_atol * settings.cg_tol / 1e-3)
        _record(history, progress, level, it, loss, rms, c, result, steps, start, cage=x)
        if deadline is not None and time.perf_counter() > deadline:
            reason = "time_limit"
            break
    if energies is not None and reason != "converged":
        last = None if c is None else c["face"]
        energies.append(measured_energy(correspondences(problem, x, loop.search, loop.candidates, last), loop.s2t_weight))
    return x, reason


def measured_energy(c: dict, s2t_weight: float) -> float:
    """``mean d_scan^2 + s2t_weight * mean d_surface^2`` of :func:`correspondences` ``c``."""
    return float(np.mean(c["dist"] ** 2) + s2t_weight * np.mean(c["plane"] ** 2))


def _record(history, progress, level, it, loss, rms, c, result, steps, start, cage=None):
    rec = dict(
        level=int(level),
        iteration=int(it),
        loss=float(loss),
        scan_to_surface_rms=rms,
        scan_to_surface_max=float(np.max(c["dist"])),
        surface_to_scan_rms=float(np.sqrt(np.mean(c["plane"] ** 2))),
        solver_result=result,
        solver_steps=int(steps),
        seconds=time.perf_counter() - start,
    )
    history.append(rec)
    if progress is not None:
        progress(rec if cage is None else dict(rec, cage=cage))


@contextlib.contextmanager
def float64():
    """Compute in float64 inside, restoring the caller's ``jax_enable_x64`` afterwards.

    The global flag is switched, not the thread-local ``jax.enable_x64`` context: ``sj.plan``
    packs its tables on worker threads, which do not see a thread-local setting.
    """
    before = bool(jax.config.jax_enable_x64)
    jax.config.update("jax_enable_x64", True)
    try:
        yield
    finally:
        jax.config.update("jax_enable_x64", before)
