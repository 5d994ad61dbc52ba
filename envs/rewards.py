"""Reward shaping helpers with DM Control's definitions, in jax.numpy."""

from __future__ import annotations

import math

import jax.numpy as jnp

_SIGMOIDS = ("gaussian", "linear", "quadratic")


def tolerance(
    x,
    bounds: tuple[float, float] = (0.0, 0.0),
    margin: float = 0.0,
    sigmoid: str = "gaussian",
    value_at_margin: float = 0.1,
):
    """DM Control's ``rewards.tolerance``: 1 inside ``bounds``, decaying outside.

    With ``d`` = distance to the nearest bound divided by ``margin``: ``gaussian`` gives
    ``value_at_margin ** (d ** 2)``, ``linear`` gives ``max(0, 1 - (1 - v) d)``,
    ``quadratic`` gives ``1 - (1 - v) d^2`` while ``sqrt(1 - v) d < 1`` (else 0). With
    ``margin == 0`` the result is the 0/1 indicator of the bounds.

    Args:
        x: array of any shape.
        bounds: (lower, upper); either may be +-inf.
        margin: non-negative float.
        sigmoid: one of "gaussian", "linear", "quadratic".
        value_at_margin: value at distance ``margin`` (in (0, 1) for gaussian, [0, 1) else).

    Returns:
        float array of the shape of ``x``.
    """
    lower, upper = bounds
    if lower > upper:
        raise ValueError(f"tolerance: lower bound {lower} exceeds upper bound {upper}")
    if margin < 0:
        raise ValueError(f"tolerance: margin must be non-negative, got {margin}")
    if sigmoid not in _SIGMOIDS:
        raise ValueError(f"tolerance: unknown sigmoid '{sigmoid}'; valid: {', '.join(_SIGMOIDS)}")
    x = jnp.asarray(x, jnp.float32)
    in_bounds = (lower <= x) & (x <= upper)
    if margin == 0:
        return jnp.where(in_bounds, 1.0, 0.0)
    d = jnp.where(x < lower, lower - x, x - upper) / margin
    if sigmoid == "gaussian":
        if not 0 < value_at_margin < 1:
            raise ValueError(f"gaussian tolerance needs 0 < value_at_margin < 1, got {value_at_margin}")
        scale = math.sqrt(-2.0 * math.log(value_at_margin))
        value = jnp.exp(-0.5 * (d * scale) ** 2)
    else:
        if not 0 <= value_at_margin < 1:
            raise ValueError(f"{sigmoid} tolerance needs 0 <= value_at_margin < 1, got {value_at_margin}")
        if sigmoid == "linear":
            scaled = d * (1.0 - value_at_margin)
            value = jnp.where(jnp.abs(scaled) < 1, 1.0 - scaled, 0.0)
        else:
            scaled = d * math.sqrt(1.0 - value_at_margin)
            value = jnp.where(jnp.abs(scaled) < 1, 1.0 - scaled**2, 0.0)
    return jnp.where(in_bounds, 1.0, value)
