"""Local subdivision matrices, their spectra and the smoothness criteria of the eigen-analysis.

The tools of the classical analysis of a stationary scheme near an extraordinary vertex (Doo and
Sabin 1978; Ball and Storry 1988; Reif, "A unified approach to subdivision algorithms near
extraordinary vertices", CAGD 12, 1995; Zorin, "Stationary subdivision and multiresolution surface
representations", PhD thesis, Caltech 1998; Peters and Reif, "Subdivision Surfaces", Springer
2008), built from the stencils that the library runs, not from a second copy of the weights:

* :func:`subdivision_matrix` runs the scheme's own plan (``sj.plan(faces, scheme, steps).matrix()``,
  or ``subdiv_jax.curves.plan(...)`` for curves) on a canonical mesh: a vertex of the given valence
  with regular rings of triangles or quads around it (a half disk with ``boundary=True``), and
  restricts the map to the *invariant neighbourhood* of the centre: the smallest face ring
  ``N_k`` (``N_0`` the centre, ``N_k`` every vertex of a face touching ``N_{k-1}``) whose refined
  copy depends on ``N_k`` alone. Child and parent vertices are matched by topology: both
  neighbourhoods are numbered by the same breadth-first walk over faces, counter-clockwise,
  starting at the centre (primal schemes keep their old vertices first, so the centre is the same
  vertex) and at the child neighbour of the centre that lies on the shortest path to the parent's
  first neighbour. Where that path is not unique (sqrt(3) turns the neighbourhood by half a
  sector per step) two steps are analysed together. Curves use the index order around the centre.
  Dual schemes (Doo-Sabin, midedge, biquartic) keep no vertex: their neighbourhoods are centred on
  an ``n``-gon (:mod:`subdiv_jax.analysis.dual`), ``N_0`` its corners; ``valence`` is then ``n``.
* :func:`analyse` returns the spectrum and the criteria in an :class:`Analysis`.

Criteria (``lambda_i`` sorted by decreasing magnitude):

* eigenvalues bounded by 1; rows summing to 1 (affine invariance), so ``lambda_0 = 1`` with the
  eigenvector of ones, and it must be simple (``|lambda_1| < 1``);
* surfaces, interior vertex: Reif's condition ``1 = lambda_0 > |lambda_1| = |lambda_2| > |lambda_3|``
  with ``lambda_1 = lambda_2`` real and positive and a two-dimensional eigenspace (no Jordan
  block); boundary vertex: ``1 > lambda_1 >= lambda_2 > |lambda_3|`` (real, positive, independent
  eigenvectors: at a boundary the pair need not be equal; Zorin 1998, ch. 4; Biermann, Levin and
  Zorin, "Piecewise smooth subdivision surfaces with normal control", SIGGRAPH 2000);
* curves: ``1 = lambda_0 > lambda_1 > |lambda_2|``, ``lambda_1`` real and positive;
* the characteristic map, the limit of the planar control net made of the two subdominant
  eigenvectors (curves: the one), must be regular and injective (Reif 1995). It is checked
  numerically on the control net after a few more steps of the scheme (``map_levels``), over the
  part of the refined mesh that ``N_k`` determines: every face must keep its orientation
  (regularity), the faces must not overlap (their areas add up to the area the outline encloses)
  and the outline must wind once around the centre (injectivity); for curves the refined
  eigenvector must be strictly monotone.

``smooth`` is all of these together: Reif's sufficient condition for a tangent plane (C1) at the
extraordinary point, for a scheme that is C1 on regular meshes; it is a numerical test, and for
curves only the necessary eigen-conditions at the centre.

The modules: :mod:`subdiv_jax.neighbourhood` (the canonical meshes, shared with the evaluator's
Stam tables), :mod:`~subdiv_jax.analysis.neighbourhood` (neighbourhoods and the :class:`LocalMatrix`
on them), :mod:`~subdiv_jax.analysis.local` (the local matrix of a scheme),
:mod:`~subdiv_jax.analysis.dual` (its face-centred neighbourhoods), :mod:`~subdiv_jax.analysis.spectrum`
(the spectrum and the criteria), :mod:`~subdiv_jax.analysis.charmap` (the characteristic map),
:mod:`~subdiv_jax.analysis.plots`; their public names are this package's.
"""

from .charmap import CharacteristicMap
from .local import DUAL_SCHEMES, curve_schemes, local_matrix, subdivision_matrix, surface_schemes
from .neighbourhood import LocalMatrix, invariant_block, walk_from
from .plots import plot_characteristic_map, plot_spectrum, save_figure
from .spectrum import Analysis, analyse, characteristic_map, format_eigenvalue

__all__ = [
    "DUAL_SCHEMES",
    "Analysis",
    "CharacteristicMap",
    "LocalMatrix",
    "analyse",
    "characteristic_map",
    "curve_schemes",
    "format_eigenvalue",
    "invariant_block",
    "local_matrix",
    "plot_characteristic_map",
    "plot_spectrum",
    "save_figure",
    "subdivision_matrix",
    "surface_schemes",
    "walk_from",
]
