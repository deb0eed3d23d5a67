"""fitting: fit subdivision control cages to scans (meshes or point clouds).

::

    import fitting
    result = fitting.fit(points, cage_vertices, cage_faces, scheme="loop", levels=3)
    result.vertices, result.faces, result.report   # fitted cage; metrics and history

One idea per module: :mod:`~fitting.targets` (scans: loading, area-uniform sampling with
normals), :mod:`~fitting.cage` (initial cage by topology-preserving decimation, repaired to a
manifold), :mod:`~fitting.quadcage` (quad-dominant cages for the polygon schemes),
:mod:`~fitting.correspond` (exact footpoints), :mod:`~fitting.losses` (the energy, on the host)
and :mod:`~fitting.residuals` (the same in JAX), :mod:`~fitting.alternating` (the outer footpoint
loop around a direct solve, :mod:`~fitting.direct`, or an optimistix one, :mod:`~fitting.solve`),
:mod:`~fitting.lifted` (cage and
limit-surface footpoints jointly, ``method="lifted"``) on :mod:`~fitting.limit_surface` (the device
patch table and ptex walk in bucketed shapes), :mod:`~fitting.adaptive` (grow the cage until a
tolerance is met), :mod:`~fitting.report` (metrics and picture, drawn by :mod:`~fitting.render`),
:mod:`~fitting.fit` (the entry point) and :mod:`~fitting.cli` (``subdiv fit``).
"""

from .adaptive import fit_to_tolerance
from .cage import decimate, initial_cage, repair
from .errors import CageError, EmptyTargetError, FitError, SolverError
from .fit import FitOptions, FitResult, fit
from .targets import Target, from_mesh, from_points, load_target

__all__ = [
    "CageError",
    "EmptyTargetError",
    "FitError",
    "FitOptions",
    "FitResult",
    "SolverError",
    "Target",
    "decimate",
    "fit",
    "fit_to_tolerance",
    "from_mesh",
    "from_points",
    "initial_cage",
    "load_target",
    "repair",
]
