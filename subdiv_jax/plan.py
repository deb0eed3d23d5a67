"""A compiled subdivision plan: the topology work done once on the host, applied on the device.

``sj.plan(faces, scheme="loop", levels=k)`` validates the mesh, builds the topology of every
level, runs the scheme's rules with the shared crease machinery and packs the resulting sparse maps
into :class:`~subdiv_jax.stencil.Stencil`\\ s. The :class:`Plan` is a pytree (an equinox Module):
its stencil arrays are leaves, the host-side description (faces, report, sizes) is static, so
``jax.jit``, ``jax.grad`` and ``jax.vmap`` see only arrays, and two plans of the same sizes share
one compiled program.

Two evaluations of a ``k``-level plan:

* ``"levels"``: one stencil per level, applied in turn (smallest tables, fastest on CPU);
* ``"factorised"``: one stencil from the control vertices straight to level ``k`` (the product of
  the level maps, as OpenSubdiv's factorised stencil tables).

``limit=True`` applies the limit-position masks of :mod:`subdiv_jax.limit` after the last level;
``plan.tangents`` and ``plan.normals`` apply its tangent masks to the refined vertices, built with
the plan (``limit=True`` or ``tangents=True``) or by :meth:`Plan.with_tangent_masks`: masks are
leaves, the plan is plain data, no call redoes host work.
"""

from __future__ import annotations

import dataclasses
import warnings
from concurrent.futures import ThreadPoolExecutor

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp
from jaxtyping import Array, Float, Int

from . import creases as crease_rules
from . import limit as limit_rules
from . import limit_stencils
from .errors import NonFiniteError, OptionError, PerformanceWarning, PrecisionWarning, VertexCountError, outside_stacklevel
from .host_levels import compose, host_maps
from .level_maps import LevelMap, host_levels_of, packed_level, refine, working
from .mesh import Faces, as_faces
from .parameters import checked_bounds, override_parameters, sharpness_bounds
from .plan_info import PlanInfo, masks_from_inputs
from .prepared import Prepared, prepare
from .refinement import build_levels
from .schemes import SCHEMES
from .schemes.base import Scheme
from .stencil import Stencil, on_device

#: Schemes whose maps are affine in a fading crease's sharpness (``learnable_sharpness=True``;
#: the schemes' ``LEARNABLE_SHARPNESS`` trait).
SHARPNESS_SCHEMES = tuple(name for name, cls in SCHEMES.items() if cls.LEARNABLE_SHARPNESS)
EVALUATIONS = ("levels", "factorised")


class Plan(eqx.Module):
    """A subdivision operator from control vertices ``[..., V, C]`` to refined ``[..., V', C]``.

    Call it on a cage: ``plan(cage)``. A scheme's learnable parameters (``learnable_beta=True``
    for Loop) live in ``plan.params``; ``plan(cage, beta=table)`` differentiates with respect to
    them. A plan built with ``limit=True`` gives limit positions; ``plan.tangents(cage)`` and
    ``plan.normals(cage)`` give the limit tangents and normals of a plan with tangent masks
    (``limit=True``, ``tangents=True`` or :meth:`with_tangent_masks`).
    """

    level_maps: tuple[LevelMap, ...]
    composed: Stencil | None
    params: dict[str, Float[Array, " entries"]]
    face_levels: tuple[Int[Array, "faces corners"], ...]
    counts: Int[Array, "levels_plus_1 2"]
    info: PlanInfo = eqx.field(static=True)
    limit_maps: limit_stencils.LimitStencils | None = None
    param_bounds: dict[str, Int[Array, "entries 2"]] = eqx.field(default_factory=dict)

    def __call__(
        self, cage: Float[Array, "*batch vertices channels"], **params: Array
    ) -> Float[Array, "*batch refined channels"]:
        if self._stacked():
            return jax.vmap(_apply)(self, self._stack_cage(cage), self._parameters(params))
        return _apply(self, self._cage(cage), self._parameters(params))

    def _stacked(self) -> bool:
        """A stack of plans (not under vmap): one mesh per leading index."""
        return self.counts.ndim == 3

    def _stack_cage(self, cage) -> Array:
        cage = self._cage(cage)
        if cage.shape[0] != self.info.batch:
            raise VertexCountError(f"this stack of {self.info.batch} plans takes cages [{self.info.batch}, ..., "
                                   f"{self.n_in}, C], got shape {tuple(cage.shape)}")
        return cage

    def __reduce__(self):
        # A pickled plan is its plan file (device arrays and a JSON description): small, no code.
        if self.info.batch is not None or self._traced():
            return super().__reduce__()
        from .plan_file import plan_bytes, plan_from_bytes

        return plan_from_bytes, (plan_bytes(self),)

    def tangents(
        self, cage: Float[Array, "*batch vertices channels"], **params: Array
    ) -> tuple[Float[Array, "*batch refined channels"], Float[Array, "*batch refined channels"]]:
        """The limit tangents ``(t1, t2)`` at the limit points of the refined vertices (the tangent
        masks of :mod:`subdiv_jax.limit` applied to the refined vertices, with or without
        ``limit=True``). Unnormalised; ``t1 x t2`` points to the side the faces are oriented to.

        The masks are leaves of the plan, built with it (``sj.plan(..., tangents=True)`` or
        ``limit=True``) or by :meth:`with_tangent_masks`; a plan without them builds them on the
        host at every call and warns (:class:`~subdiv_jax.errors.PerformanceWarning`).

        Raises:
            OptionError: a traced or stacked plan without tangent masks, or a scheme without any
                (the message says why).
        """
        maps = self._tangent_maps()
        if self._stacked():
            return jax.vmap(_apply_tangents)(self, maps, self._stack_cage(cage), self._parameters(params))
        return _apply_tangents(self, maps, self._cage(cage), self._parameters(params))

    def normals(
        self, cage: Float[Array, "*batch vertices 3"], **params: Array
    ) -> Float[Array, "*batch refined 3"]:
        """Unit limit normals ``t1 x t2 / |t1 x t2|`` at the limit points of the refined vertices
        (zero where the tangents are parallel); see :meth:`tangents`."""
        t1, t2 = self.tangents(cage, **params)
        return limit_stencils.unit_normals(t1, t2)

    def with_tangent_masks(self) -> "Plan":
        """This plan with its tangent masks as device leaves (outputs unchanged; the plan itself if
        it has them): what ``sj.plan(..., tangents=True)`` builds, from a plan built without them
        (the masks are built from its inputs: its host work once more). Call it once, outside
        ``jax.jit``, and keep the plan it returns."""
        if self.limit_maps is not None:
            return self
        info = self._host("plan.with_tangent_masks()")
        if info.batch is not None:
            raise OptionError("plan.with_tangent_masks() of a stack of plans: stack plans built with tangents=True")
        masks = self._limit_masks()
        maps = limit_stencils.LimitStencils.from_masks(masks, self._dtype(), position=False)
        return Plan(self.level_maps, self.composed, self.params, self.face_levels, self.counts,
                    dataclasses.replace(info, limit=masks), maps, self.param_bounds)

    def _traced(self) -> bool:
        return any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(self))

    def _host(self, what: str) -> PlanInfo:
        """The host-side info, refused while the plan is traced: plans of the same sizes share one
        compiled program, so host data read under ``jit``/``vmap`` could be another mesh's."""
        if self._traced():
            raise OptionError(
                f"{what} is host data of the plan and cannot be read from a traced plan (an argument of "
                "jax.jit/vmap): read it outside the traced function, or close over the plan"
            )
        return self.info

    def _tangent_maps(self) -> limit_stencils.LimitStencils:
        maps = self.limit_maps
        fix = "build it with sj.plan(..., tangents=True) (or limit=True), or take plan.with_tangent_masks() once"
        if maps is None and (self._traced() or self.info.batch is not None):
            raise OptionError(f"plan.tangents/plan.normals of this plan need its tangent masks as leaves: {fix}, outside jit")
        if maps is None:
            warnings.warn(PerformanceWarning(
                f"plan.tangents/plan.normals build the tangent masks on the host at every call of a plan built "
                f"without them: {fix}"), stacklevel=outside_stacklevel())
            maps = limit_stencils.LimitStencils.from_masks(self._limit_masks(), self._dtype(), position=False)
        if maps.tangent1 is None:
            raise OptionError(f"no limit tangents: {maps.tangent_error}")
        return maps

    def _limit_masks(self) -> limit_rules.LimitMasks:
        """The last level's host limit masks: those built with the plan, a loaded ``limit=True``
        plan's read back from its stencils, else built from the plan's inputs (host work, each call)."""
        info = self._host("the limit masks")
        if info.batch is not None:
            raise OptionError("the limit masks of a stack of plans: take them from the plans that were stacked")
        if info.limit is not None:
            return info.limit
        if self.limit_maps is not None and self.limit_maps.position is not None:
            return limit_stencils.masks_from_stencils(self.limit_maps)
        return masks_from_inputs(info, self._host_faces(0))

    def _host_faces(self, level: int) -> Faces:
        """Host faces of a level: the plan's own, or read from its leaves (a loaded plan)."""
        info = self._host("the host faces")
        if info.faces is not None:
            return info.faces[level]
        return as_faces(self.faces_at(level), int(self.counts[level, 0]))

    def _host_levels(self) -> list:
        """Host matrices of the levels (:data:`~subdiv_jax.host_levels.HostLevels`): the plan's
        own, or read back from its tables (a loaded or stacked plan)."""
        info = self._host("the host matrices")
        return info.host_levels if info.host_levels is not None else host_levels_of(self.level_maps, self.composed)

    def _dtype(self):
        return self.info.dtype

    def _cage(self, cage) -> Array:
        if not isinstance(cage, jax.core.Tracer):
            check_finite(cage)
        cage = jnp.asarray(cage)
        if not jnp.issubdtype(cage.dtype, jnp.floating):
            cage = cage.astype(jnp.result_type(float))
        if cage.ndim < 2 or cage.shape[-2] != self.n_in:
            own = self.counts[..., 0, 0]
            own = None if isinstance(own, jax.core.Tracer) else np.asarray(own).reshape(-1).tolist()
            own = own[0] if own and len(set(own)) == 1 else None  # a mesh's (or every stacked mesh's) own count
            mesh = f"its mesh's {own} vertices zero-padded to {self.n_in}" if own and own != self.n_in else f"its mesh has {self.n_in} vertices"
            raise VertexCountError(f"this plan takes cages of shape [..., {self.n_in}, C] ({mesh}), got shape {tuple(cage.shape)}")
        if cage.dtype.itemsize > np.dtype(self._dtype()).itemsize:
            warnings.warn(
                PrecisionWarning(
                    f"a {cage.dtype.name} cage through a plan with {np.dtype(self._dtype()).name} weights keeps "
                    f"only {np.dtype(self._dtype()).name} precision: build the plan with dtype={cage.dtype.name} "
                    "(the default under jax_enable_x64)"
                ),
                stacklevel=outside_stacklevel(),
            )
        return cage

    def _parameters(self, given: dict) -> dict:
        return checked_bounds(override_parameters(self.params, given, "plan"), self.param_bounds)

    @property
    def beta(self) -> Array | None:
        """Loop's learnable beta: per valence, or per cage vertex (``None`` unless ``learnable_beta``)."""
        return self.params.get("beta")

    @property
    def scheme(self) -> str:
        return self.info.scheme

    @property
    def levels(self) -> int:
        return self.info.levels

    @property
    def n_in(self) -> int:
        """Number of control vertices."""
        return self.info.n_vertices[0]

    @property
    def n_out(self) -> int:
        """Number of refined vertices."""
        return self.info.n_vertices[-1]

    @property
    def faces(self) -> np.ndarray:
        """Refined faces, ``[F', k] int32`` (``-1``-padded for mixed polygons); a numpy array,
        or the traced leaf inside ``jax.jit``/``vmap``."""
        return self.faces_at(self.levels)

    def faces_at(self, level: int) -> np.ndarray:
        """Faces of an intermediate level ``0 <= level <= levels`` (as :attr:`faces`)."""
        if not 0 <= level <= self.levels:
            raise OptionError(f"level must be in 0..{self.levels}, got {level!r}")
        leaf = self.face_levels[level]
        if isinstance(leaf, jax.core.Tracer) or self.info.batch is not None:
            return leaf  # traced, or a stack of plans: the padded faces ([B, F_max, k], rows of -1 past each mesh's)
        return np.asarray(leaf)[: int(self.counts[level, 1])]

    @property
    def n_vertices_in(self):
        """The mesh's own number of control vertices (``n_in`` is the padded size of a bucketed or
        stacked plan); an int, or ``[B]`` for a stack of plans."""
        return self._count(0, 0)

    @property
    def n_vertices_out(self):
        """The mesh's own number of refined vertices (rows past it are exactly zero)."""
        return self._count(self.levels, 0)

    def _count(self, level: int, column: int):
        c = self.counts[..., level, column]
        return c if isinstance(c, jax.core.Tracer) or c.ndim else int(c)

    @property
    def report(self) -> dict:
        """What the plan did with the input: non-manifold vertices made sharp, boundary corners."""
        return self._host("plan.report").report

    def matrix(self, **params) -> sp.csr_matrix:
        """The composed map from control to refined vertices as a scipy CSR matrix ``[V', V]``
        (with the plan's parameter values, or those given; the limit mask included for a plan
        built with ``limit=True``)."""
        info = self._host("plan.matrix()")
        if info.batch is not None:
            raise OptionError("plan.matrix() of a stack of plans: take it from the plans that were stacked")
        values = {k: np.asarray(v, dtype=np.float64) for k, v in self._parameters(params).items()}
        mats = host_maps(self._host_levels(), values)
        if self.limit_maps is not None and self.limit_maps.position is not None:
            mats.append(self._limit_masks().position)
        return compose(mats, self.n_in)


def _refine(plan: Plan, x: Array, params: dict[str, Array]) -> Array:
    return refine(plan.level_maps, plan.composed, x, params)


def check_finite(cage) -> None:
    """Refuse a concrete cage with NaN or infinite coordinates, or values the plan's float type
    cannot hold (they would come back infinite). Traced cages are not checked: under ``jit`` pass
    the cage through :func:`finite_checked` (``sj.finite_checked``) for a run-time check.

    Raises:
        NonFiniteError: naming the first bad vertex.
    """
    arr = np.asarray(cage)
    if not np.issubdtype(arr.dtype, np.floating):
        return
    limit = float(np.finfo(jax.dtypes.canonicalize_dtype(arr.dtype)).max)  # float64 is float32 without x64
    bad = ~np.isfinite(arr) | (np.abs(arr) > limit)
    if bad.any():
        flat = np.moveaxis(bad, -2, 0).reshape(arr.shape[-2], -1).any(axis=1) if arr.ndim >= 2 else bad.reshape(1)
        v = int(np.nonzero(flat)[0][0])
        raise NonFiniteError(
            f"the cage has NaN, infinite or out-of-range coordinates (beyond {limit:.3g}, the largest "
            f"value of the computation's float type) at {int(flat.sum())} vertices, first at vertex {v}"
        )


def finite_checked(cage: Array) -> Array:
    """``cage`` with a run-time check that it is finite, for traced cages (``jax.jit``): an
    ``equinox.error_if`` that stops the program with a ``NonFiniteError``-like message."""
    cage = jnp.asarray(cage)
    return eqx.error_if(cage, ~jnp.all(jnp.isfinite(cage)), "the cage has NaN or infinite coordinates")


@jax.jit
def _apply(plan: Plan, cage: Array, params: dict[str, Array]) -> Array:
    x = _refine(plan, working(cage), params)
    if plan.limit_maps is not None and plan.limit_maps.position is not None:
        x = plan.limit_maps.position(x)
    return jnp.moveaxis(x, 0, -2).astype(cage.dtype)


@jax.jit
def _apply_tangents(plan: Plan, maps: limit_stencils.LimitStencils, cage: Array, params: dict[str, Array]):
    x = _refine(plan, working(cage), params)
    return tuple(jnp.moveaxis(m(x), 0, -2).astype(cage.dtype) for m in (maps.tangent1, maps.tangent2))


def plan(
    faces,
    scheme: str | Scheme = "loop",
    levels: int = 1,
    *,
    n_vertices: int | None = None,
    boundary: str = "edge_only",
    creases=None,
    crease_sharpness=None,
    corners=None,
    corner_sharpness=None,
    crease_method: str = "uniform",
    learnable_sharpness: bool = False,
    evaluation: str = "levels",
    limit: bool = False,
    tangents: bool = False,
    bucket: bool = False,
    dtype=None,
    **scheme_options,
) -> Plan:
    """Compile the subdivision of a mesh topology into a :class:`Plan`.

    Args:
        faces: ``[F, k]`` vertex indices, a ``-1``-padded array or list of lists for mixed
            polygons, or a ``trimesh.Trimesh``.
        scheme: one of ``subdiv_jax.schemes.SCHEMES``, or a scheme object (``sj.Loop(beta="warren")``),
            whose options become the plan's (a keyword option it was also given is an
            :class:`OptionError`).
        levels: number of refinement steps (0 gives the identity).
        n_vertices: number of control vertices (default ``max(faces) + 1``); unreferenced vertices
            are kept and map to themselves.
        boundary: ``"edge_only"`` (boundary vertices follow the crease rule) or
            ``"edge_and_corner"`` (also fix vertices with one face and two edges), as OpenSubdiv.
        creases: ``[E, 2]`` vertex pairs of sharp edges; ``crease_sharpness``: ``[E]`` floats
            (default infinite; ``>= 10`` is infinite, as in OpenSubdiv).
        corners: vertex indices of sharp vertices; ``corner_sharpness``: ``[N]`` floats.
        crease_method: how semi-sharp creases pass to the children: ``"uniform"`` (``s - 1``) or
            ``"chaikin"`` (sharpness averaged along the crease first), as OpenSubdiv's options.
        learnable_sharpness: keep the crease tags' sharpness as a differentiable table
            ``plan.params["crease_sharpness"]`` (Loop and Catmull-Clark, uniform method):
            ``plan(cage, crease_sharpness=s)`` is exact, with exact derivatives, while each tag
            stays in the unit interval ``[floor(s0), floor(s0) + 1]`` of its build-time value
            ``s0`` (which levels a crease is sharp, fading or smooth at is fixed by the plan).
        evaluation: ``"levels"`` or ``"factorised"`` (see the module docstring).
        bucket: round every shape of the plan up to a bucket, so that meshes of similar size give
            plans of identical leaf shapes (one compiled program; :mod:`subdiv_jax.batching`);
            ``plan.n_in``/``n_out`` are then the padded sizes.
        limit: give the limit positions of the level-``k`` vertices (the limit masks of
            :mod:`subdiv_jax.limit` after the last level; ``levels=0``: the limit points of the
            control vertices). Loop, Catmull-Clark and interpolating schemes.
        tangents: build the tangent masks too (leaves of the plan), for ``plan.tangents`` and
            ``plan.normals`` of the refined vertices (``limit=True`` builds them as well). Loop and
            Catmull-Clark, learnable parameters allowed (the masks do not depend on them).
        dtype: weight dtype (default float32, float64 when ``jax_enable_x64`` is on).
        **scheme_options: the scheme's own options, e.g. Loop's ``beta="loop" | "warren"`` (or a
            number, or a per-valence table) and ``learnable_beta=True`` (or ``"per_vertex"``).

    Raises:
        SubdivError: any problem with the input, with the offending face, edge or vertex named.
    """
    if not isinstance(levels, (int, np.integer)) or isinstance(levels, bool) or levels < 0:
        raise OptionError(f"levels must be a non-negative integer, got {levels!r}")
    if evaluation not in EVALUATIONS:
        raise OptionError(f"evaluation must be one of {EVALUATIONS}, got {evaluation!r}")
    if not isinstance(limit, (bool, np.bool_)):
        raise OptionError(f"limit must be True or False, got {limit!r}")
    if not isinstance(tangents, (bool, np.bool_)):
        raise OptionError(f"tangents must be True or False, got {tangents!r}")
    if not isinstance(bucket, (bool, np.bool_)):
        raise OptionError(f"bucket must be True or False, got {bucket!r}")
    if bucket and evaluation != "levels":
        raise OptionError("bucket=True needs evaluation='levels'")
    prep = prepare(
        faces, scheme, scheme_options, n_vertices=n_vertices, boundary=boundary, creases=creases,
        crease_sharpness=crease_sharpness, corners=corners, corner_sharpness=corner_sharpness,
        crease_method=crease_method, dtype=dtype, levels=int(levels),
    )
    rules = prep.rules
    parameters = rules.parameters(prep.topo)
    tags = None
    if learnable_sharpness:
        if not rules.LEARNABLE_SHARPNESS or crease_method != "uniform":
            raise OptionError(
                f"learnable_sharpness needs crease_method='uniform' and a scheme in {SHARPNESS_SCHEMES}"
            )
        if creases is None or not len(creases):
            raise OptionError("learnable_sharpness needs creases= (the tags whose sharpness is learned)")
        tags = crease_rules.tag_of_edges(prep.topo, creases, crease_sharpness)
        values = crease_rules.normalise(np.broadcast_to(
            np.inf if crease_sharpness is None else np.asarray(crease_sharpness, np.float64),
            (len(np.asarray(creases).reshape(-1, 2)),)))
        # Infinite tags never fade: 10 (OpenSubdiv's infinity) keeps the table finite.
        parameters = dict(parameters, crease_sharpness=np.minimum(values, 10.0))
    if parameters and evaluation == "factorised":
        raise OptionError(
            f"learnable parameters {sorted(parameters)} need evaluation='levels' "
            "(the factorised map is not linear in them)"
        )
    if limit:
        limit_rules.check_scheme(rules, learnable=bool(parameters))
    if tangents:
        limit_rules.check_scheme(rules, learnable=False)
        if rules.INTERPOLATING is not None:
            raise OptionError(f"tangents=True: no limit tangents: {rules.NAME}: {rules.INTERPOLATING}")
    options = dict(boundary=boundary, evaluation=evaluation, crease_method=crease_method, **prep.scheme_options)
    # Table packing (numpy and scipy release the GIL) overlaps with the next level's topology.
    with ThreadPoolExecutor(max_workers=2) as packer:
        built = _refine_levels(prep, packer, parameters, levels=int(levels), options=options, evaluation=evaluation,
                               limit=bool(limit), tangents=bool(tangents), tags=tags)
    if bucket:
        from .batching import bucketed

        return bucketed(built)
    return built


def _refine_levels(prep: Prepared, packer, parameters, *, levels, options, evaluation, limit, tangents,
                   tags) -> Plan:
    """Run the scheme level by level and pack the stencils (the host half of :func:`plan`)."""
    dtype = prep.dtype
    pending = []  # each level's tables, packed on the packer's threads while the next level refines
    on_level = (lambda base, terms: pending.append(packed_level(base, terms, dtype, packer))) if evaluation == "levels" else None
    info = build_levels(prep, packer, parameters, levels=levels, options=options, evaluation=evaluation,
                        limit=limit, tangents=tangents, tags=tags, on_level=on_level)
    masks = limit or tangents
    made_limit = (limit_stencils.LimitStencils.from_masks_async(info.limit, packer, dtype, position=limit) if masks
                  else lambda: None)
    face_levels = tuple(on_device(f.as_array(), np.int32) for f in info.faces)
    counts = on_device([(f.n_vertices, f.n_faces) for f in info.faces], np.int32)
    if evaluation == "factorised" and info.host_levels:
        composed = Stencil.factorised([b for b, _ in info.host_levels], dtype=dtype)
        return Plan(level_maps=(), composed=composed, params={}, face_levels=face_levels, counts=counts, info=info,
                    limit_maps=made_limit())
    maps = tuple(made() for made in pending)
    limit_maps = made_limit()
    params = {name: on_device(table, dtype) for name, table in parameters.items()}
    bounds = {}
    if "crease_sharpness" in parameters:
        bounds["crease_sharpness"] = on_device(sharpness_bounds(parameters["crease_sharpness"], levels))
    return Plan(level_maps=maps, composed=None, params=params, face_levels=face_levels, counts=counts, info=info,
                limit_maps=limit_maps, param_bounds=bounds)
