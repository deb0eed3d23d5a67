"""subdiv_jax: differentiable subdivision surfaces for JAX.

Topology is compiled once on the host into stencils (:func:`plan`); geometry is applied on the
device by a jit-compiled gather of those stencils, differentiable in the cage.

Every name below is imported when first read, so host-only work (:func:`host_plan`,
:func:`build_topology`, the direct fit of ``fitting``) never imports JAX.
"""

import importlib
import importlib.util
import sys
import types

from .startup import guard_start_up

guard_start_up()

#: Each public name: ``(module, attribute)``, or ``(module, None)`` for a submodule.
_EXPORTS = {
    "analysis": ("analysis", None),
    "curves": ("curves", None),
    "distances": ("distances", None),
    "errors": ("errors", None),
    "SubdivError": ("errors", "SubdivError"),
    "limit": ("limit", None),
    "ptex": ("ptex", None),
    "stack_plans": ("batching", "stack_plans"),
    "use_compilation_cache": ("compilation_cache", "use_compilation_cache"),
    "EvalStencil": ("evaluator", "EvalStencil"),
    "Evaluator": ("evaluator", "Evaluator"),
    "evaluator": ("evaluator", "evaluator"),
    "HostPlan": ("host_plan", "HostPlan"),
    "host_plan": ("host_plan", "host_plan"),
    "Faces": ("mesh", "Faces"),
    "as_faces": ("mesh", "as_faces"),
    "Plan": ("plan", "Plan"),
    "finite_checked": ("plan", "finite_checked"),
    "plan": ("plan", "plan"),
    "load_plan": ("plan_file", "load_plan"),
    "save_plan": ("plan_file", "save_plan"),
    "Scheme": ("schemes.base", "Scheme"),
    "Biquartic": ("schemes.biquartic", "Biquartic"),
    "Butterfly": ("schemes.butterfly", "Butterfly"),
    "CatmullClark": ("schemes.catmull_clark", "CatmullClark"),
    "DooSabin": ("schemes.doo_sabin", "DooSabin"),
    "Kobbelt": ("schemes.kobbelt", "Kobbelt"),
    "Loop": ("schemes.loop", "Loop"),
    "Midedge": ("schemes.midedge", "Midedge"),
    "Midpoint": ("schemes.midpoint", "Midpoint"),
    "Sqrt3": ("schemes.sqrt3", "Sqrt3"),
    "Stencil": ("stencil", "Stencil"),
    "subdivide": ("subdivide", "subdivide"),
    "Topology": ("topology", "Topology"),
    "build_topology": ("topology", "build_topology"),
}

__all__ = sorted(_EXPORTS)


class _Package(types.ModuleType):
    """This package: its public names (and any submodule, ``sj.io``) imported on first use. A
    submodule that shares its name with a function (``plan``, ``host_plan``, ``evaluator``,
    ``subdivide``) does not replace the function when it is imported (as ``from .plan import plan``
    in this file would not)."""

    def __getattr__(self, name):
        module, attribute = _EXPORTS.get(name, (name, None))  # any submodule, too (sj.schemes, sj.io)
        if name not in _EXPORTS and (name.startswith("_") or importlib.util.find_spec(f"{__name__}.{name}") is None):
            raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
        value = importlib.import_module(f"{__name__}.{module}")
        if attribute is not None:
            value = getattr(value, attribute)
        super().__setattr__(name, value)
        return value

    def __setattr__(self, name, value):
        if isinstance(value, types.ModuleType) and _EXPORTS.get(name, (None, None))[1] is not None:
            return  # the import system binding a submodule over the function of the same name
        super().__setattr__(name, value)

    def __dir__(self):
        return sorted(set(super().__dir__()) | set(_EXPORTS))


sys.modules[__name__].__class__ = _Package
