"""subdiv_jax: differentiable subdivision surfaces for JAX.

Topology is compiled once on the host into stencils (:func:`plan`); geometry is applied on the
device by a jit-compiled gather of those stencils, differentiable in the cage.
"""

from .startup import guard_start_up

guard_start_up()

from . import analysis, curves, distances, errors, limit, ptex  # noqa: E402
from .batching import stack_plans  # noqa: E402
from .compilation_cache import use_compilation_cache  # noqa: E402
from .errors import SubdivError  # noqa: E402
from .evaluator import EvalStencil, Evaluator, evaluator  # noqa: E402
from .host_plan import HostPlan, host_plan  # noqa: E402
from .mesh import Faces, as_faces  # noqa: E402
from .plan import Plan, finite_checked, plan  # noqa: E402
from .plan_file import load_plan, save_plan  # noqa: E402
from .schemes.base import Scheme  # noqa: E402
from .schemes.biquartic import Biquartic  # noqa: E402
from .schemes.butterfly import Butterfly  # noqa: E402
from .schemes.catmull_clark import CatmullClark  # noqa: E402
from .schemes.doo_sabin import DooSabin  # noqa: E402
from .schemes.kobbelt import Kobbelt  # noqa: E402
from .schemes.loop import Loop  # noqa: E402
from .schemes.midedge import Midedge  # noqa: E402
from .schemes.midpoint import Midpoint  # noqa: E402
from .schemes.sqrt3 import Sqrt3  # noqa: E402
from .stencil import Stencil  # noqa: E402
from .subdivide import subdivide  # noqa: E402
from .topology import Topology, build_topology  # noqa: E402

__all__ = [
    "Biquartic",
    "Butterfly",
    "CatmullClark",
    "DooSabin",
    "Kobbelt",
    "Loop",
    "Midedge",
    "Midpoint",
    "Scheme",
    "Sqrt3",
    "analysis",
    "EvalStencil",
    "Evaluator",
    "Faces",
    "HostPlan",
    "Plan",
    "Stencil",
    "SubdivError",
    "Topology",
    "as_faces",
    "build_topology",
    "curves",
    "distances",
    "errors",
    "evaluator",
    "finite_checked",
    "host_plan",
    "limit",
    "load_plan",
    "plan",
    "ptex",
    "save_plan",
    "stack_plans",
    "subdivide",
    "use_compilation_cache",
]
