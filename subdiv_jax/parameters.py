"""Learnable parameters of plans and curve plans: tables given at call time in place of the
built ones (:func:`override_parameters`), and the intervals where a plan built at a crease
sharpness stays exact (:func:`sharpness_bounds`, checked by :func:`checked_bounds`).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .errors import OptionError, SharpnessError


def override_parameters(params: dict, given: dict, what: str) -> dict:
    """``params`` with the learnable tables in ``given`` replacing theirs (same names, same shapes).

    Raises:
        OptionError: a name that is not a learnable parameter, or a table of the wrong shape.
    """
    out = dict(params)
    for name, value in given.items():
        if name not in params:
            flag = {"beta": "learnable_beta", "tension": "learnable_tension", "crease_sharpness": "learnable_sharpness"}
            hint = f"; build the {what} with {flag[name]}=True" if name in flag else ""
            raise OptionError(
                f"{name!r} is not a learnable parameter of this {what} (it has {sorted(params)}){hint}"
            )
        value = jnp.asarray(value)
        if value.shape != params[name].shape:
            raise OptionError(f"{name} must have shape {params[name].shape}, got {value.shape}")
        out[name] = value
    return out


#: ``param_bounds`` entry meaning "no upper bound".
UNBOUNDED = np.iinfo(np.int32).max


def checked_bounds(params: dict, bounds: dict) -> dict:
    """``params`` after checking each bounded table against its ``[T, 3]`` intervals of
    exactness (see :func:`sharpness_bounds`): a :class:`SharpnessError` for concrete values
    outside them, an ``equinox.error_if`` check (an error when the program runs) for traced ones."""
    out = dict(params)
    for name, interval in bounds.items():
        value = params[name]
        lo = interval[..., 0].astype(value.dtype)
        hi = jnp.where(interval[..., 1] == UNBOUNDED, jnp.inf, interval[..., 1].astype(value.dtype) + 1e-9)
        below = jnp.where(interval[..., 2] == 1, value <= lo, value < lo - 1e-9)
        outside = below | (value > hi) | ~jnp.isfinite(value)
        message = (
            f"{name} outside the interval where this plan is exact (a fractional tag s0 stays in "
            "floor(s0) < s <= floor(s0) + 1, an integer one below the plan's levels at s0, one that "
            "never fades at >= levels): rebuild the plan at the new values"
        )
        if isinstance(value, jax.core.Tracer) or isinstance(interval, jax.core.Tracer):
            out[name] = eqx.error_if(value, outside, message)
        elif np.any(np.asarray(outside)):
            bad = np.nonzero(np.asarray(outside).reshape(-1))[0]
            raise SharpnessError(f"{message}; tags {bad[:10].tolist()} have {np.asarray(value).reshape(-1)[bad[:10]].tolist()}")
    return out


def sharpness_bounds(values: np.ndarray, levels: int) -> np.ndarray:
    """``[T, 3]`` int32 intervals ``(low, high, low_is_open)`` where a plan of ``levels`` levels
    built at sharpness ``values`` is exact. The maps are affine in ``s`` between integers and
    continuous from above at them, so: ``floor(s0) < s <= floor(s0) + 1`` around a fractional
    value; only ``s0`` for an integer one below ``levels`` (its map jumps there); ``s >= levels``
    for a tag that does not fade within the plan."""
    lo = np.floor(values)
    never = lo >= levels
    fractional = values != lo
    low = np.where(never, levels, lo)
    high = np.where(never, UNBOUNDED, np.where(fractional, lo + 1, lo))
    return np.stack([low, high, fractional & ~never], axis=1).astype(np.int32)
