"""The float width of stencil weights, decided on the host without importing JAX.

JAX computes in float32 unless ``jax_enable_x64`` is on; a plan's weights follow it. Host-only
code (:func:`subdiv_jax.host_plan`, the direct fit of ``fitting``) reads the same rule from here,
so it never imports JAX: while JAX is not imported, its flag is what JAX would read from the
environment at import (``JAX_ENABLE_X64``).
"""

from __future__ import annotations

import contextlib
import os
import sys

import numpy as np

from .errors import OptionError

#: Float dtypes a table's weights may have, with the unsigned type that holds their bits.
WEIGHT_BITS = {np.dtype(np.float32): np.dtype(np.uint32), np.dtype(np.float64): np.dtype(np.uint64)}

_X64_ENV = "JAX_ENABLE_X64"
_TRUE, _FALSE = ("y", "yes", "t", "true", "on", "1"), ("n", "no", "f", "false", "off", "0")


def _env_x64() -> bool:
    """``JAX_ENABLE_X64`` as JAX reads it at import (unset: off)."""
    value = os.environ.get(_X64_ENV, "0").lower()
    if value not in _TRUE + _FALSE:
        raise OptionError(f"{_X64_ENV} must be one of {_TRUE + _FALSE}, got {os.environ[_X64_ENV]!r}")
    return value in _TRUE


def x64_enabled() -> bool:
    """Whether JAX computes in float64: its flag once imported, else the environment's."""
    jax = sys.modules.get("jax")
    return bool(jax.config.jax_enable_x64) if jax is not None else _env_x64()


def weight_dtype(dtype) -> np.dtype:
    """The float dtype weights of ``dtype`` are stored in (``None``: float32, or float64 under
    x64; float64 is float32 without x64, as JAX canonicalises it).

    Raises:
        OptionError: ``dtype`` is not float32 or float64.
    """
    try:
        want = np.dtype((np.float64 if x64_enabled() else np.float32) if dtype is None else dtype)
    except TypeError:
        raise OptionError(f"dtype must be float32 or float64 (the stencil weights' precision), got {dtype!r}") from None
    if want not in WEIGHT_BITS:
        raise OptionError(f"dtype must be float32 or float64 (the stencil weights' precision), got {want.name}")
    return want if x64_enabled() else np.dtype(np.float32)


@contextlib.contextmanager
def float64():
    """JAX computes in float64 inside, whether it is imported before or inside; the caller's
    setting is restored afterwards.

    The global flag is switched, not a thread-local context: ``sj.plan`` packs its tables on
    worker threads. While JAX is not imported, the environment says float64 (what JAX reads if
    it is imported inside).
    """
    jax = sys.modules.get("jax")
    before = x64_enabled()
    if jax is not None:
        jax.config.update("jax_enable_x64", True)
    saved = os.environ.get(_X64_ENV)
    os.environ[_X64_ENV] = "1"
    try:
        yield
    finally:
        if saved is None:
            del os.environ[_X64_ENV]
        else:
            os.environ[_X64_ENV] = saved
        jax = sys.modules.get("jax")
        if jax is not None:
            jax.config.update("jax_enable_x64", before)
