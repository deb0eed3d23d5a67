"""The optimistix inner solves of the alternating method (:mod:`fitting.alternating`).

With the correspondences frozen, one outer iteration minimises the energy of
:mod:`fitting.losses` (written in JAX in :mod:`fitting.residuals`):

* ``solver="gauss_newton"`` or ``"levenberg_marquardt"``: ``optx.least_squares`` with
  ``optx.GaussNewton`` / ``optx.LevenbergMarquardt``, whose linear solves are matrix-free:
  :class:`BlockJacobiNormalCG`, conjugate gradients (``lineax.CG``) on the normal equations
  ``J^T J d = J^T r`` where ``J`` is only ever applied (``jax.linearize`` of the residuals and
  its transpose: the plan's stencils forward and backward), preconditioned by the inverse of an
  approximation of the 3 x 3 blocks of the diagonal of ``J^T J`` computed on the host;
* ``solver="bfgs"``: ``optx.BFGS`` on the robust objective itself (:func:`fitting.residuals.energy`:
  ``rho`` instead of reweighting), for losses that are not sums of squares. BFGS keeps a dense
  ``3N x 3N`` inverse Hessian, so cages above :data:`BFGS_MAX_VERTICES` vertices use
  ``optx.LBFGS``.

(The default, ``solver="direct"``, is :class:`fitting.alternating.DirectStep`, which needs none of
this.) Every optimistix result code is looked at: ``successful`` and ``max_steps_reached`` (the
inner solve is an inexact step of the outer loop, so running out of inner steps is expected) are
recorded in the history; any other code raises :class:`~fitting.errors.SolverError` with
optimistix's message. Nothing is swallowed.

These solves run in float64 (conjugate gradients on normal equations need it): ``fitting.fit``
switches JAX to float64 around the fit and restores the caller's setting afterwards.
"""

from __future__ import annotations

from dataclasses import dataclass

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx

from subdiv_jax.stencil import Stencil

from .alternating import LoopSettings, Problem, RowWeights
from .errors import SolverError
from .residuals import Terms, energy, residuals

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
        residuals, solver, x0, args=terms, max_steps=settings.max_steps, throw=False
    )
    return sol.value, sol.result, sol.stats["num_steps"]


@eqx.filter_jit
def _minimise(x0, args, settings: SolverSettings, limited: bool):
    if limited:
        solver = optx.LBFGS(rtol=settings.rtol, atol=settings.atol)
    else:
        solver = optx.BFGS(rtol=settings.rtol, atol=settings.atol)
    sol = optx.minimise(energy, solver, x0, args=args, max_steps=settings.max_steps * 8, throw=False)
    return sol.value, sol.result, sol.stats["num_steps"]


class OptimistixStep:
    """An optimistix inner solve of the alternating method (``settings.solver`` one of
    ``"gauss_newton"``, ``"levenberg_marquardt"``, ``"bfgs"``): one compiled program per problem size."""

    def __init__(self, problem: Problem, settings: SolverSettings, loop: LoopSettings):
        self.problem, self.settings, self.loop = problem, settings, loop
        self.laplacian = Stencil.from_scipy(problem.laplacian, dtype=jnp.float64)
        self.irls = settings.solver != "bfgs"  # BFGS applies rho itself

    def __call__(self, x: np.ndarray, c: dict, weights: RowWeights) -> tuple[np.ndarray, str, int]:
        terms, blocks, cg_atol = build_terms(self.problem, x, c, self.loop, weights, self.laplacian)
        return inner_solve(x, terms, blocks, self.settings, self.loop, weights.robust,
                           cg_atol * self.settings.cg_tol / 1e-3)


def build_terms(problem: Problem, x: np.ndarray, c: dict, loop: LoopSettings, rw: RowWeights, laplacian: Stencil):
    """The :class:`~fitting.residuals.Terms` and the preconditioner of one outer iteration, from
    its row weights ``rw`` (:func:`fitting.alternating.row_weights`); ``laplacian`` is
    ``problem.laplacian`` as a stencil.

    Returns ``(terms, blocks, cg_atol)``: ``blocks`` the preconditioner, ``cg_atol`` the
    conjugate-gradient tolerance.
    """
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
    terms = Terms(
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
        laplacian=laplacian,
        x_ref=jnp.asarray(x_ref),
        s_fair=jnp.asarray(sq(scale * fair)),
    )
    return terms, jnp.asarray(blocks), cg_atol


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
