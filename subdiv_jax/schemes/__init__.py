"""Subdivision schemes: each module gives its face split and its masks on the shared machinery.

``SCHEMES`` maps a scheme name to its class: every module of this package registers the classes
it lists in its own ``SCHEMES`` tuple (each with a ``NAME``). The facts other modules need of a
scheme are its class's traits (:class:`~subdiv_jax.schemes.base.Scheme`): ``SCHEMES[name].DUAL``,
``.PATCH`` ...; no module outside this package tests a scheme's name.

``sj.plan`` and ``sj.evaluator`` take a scheme by name with its options as keywords
(``sj.plan(faces, "loop", 2, beta="warren")``) or as an object (``sj.plan(faces, sj.Loop(beta="warren"), 2)``);
:func:`named` turns either into the name and the options.
"""

from __future__ import annotations

import importlib
import pkgutil

from ..errors import OptionError
from .base import Scheme

SCHEMES: dict[str, type] = {}

for _module in pkgutil.iter_modules(__path__):
    if _module.name == "base":
        continue
    _mod = importlib.import_module(f"{__name__}.{_module.name}")
    for _cls in getattr(_mod, "SCHEMES", ()):
        SCHEMES[_cls.NAME] = _cls


def named(scheme, options: dict) -> tuple[object, dict]:
    """``(name, options)`` of a scheme given as a name with keyword ``options`` or as a
    :class:`~subdiv_jax.schemes.base.Scheme` object (its own options, merged with ``options``);
    anything else comes back as it is (the caller rejects unknown names).

    Raises:
        OptionError: a keyword option that the scheme object was already given.
    """
    if not isinstance(scheme, Scheme):
        return scheme, dict(options)
    clash = sorted(set(options) & set(scheme.options))
    if clash:
        raise OptionError(
            f"scheme option {clash[0]!r} is given both to the scheme object {type(scheme).__name__} "
            f"and as a keyword ({', '.join(clash)}); give it in one place"
        )
    return scheme.NAME, {**scheme.options, **options}
