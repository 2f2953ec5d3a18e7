"""The per-sample parameters of the QSS solver: which names ``params`` may override, the neutral
value of an effect's parameter that is not given, and :func:`resolve_params`, which turns a vehicle and
``params`` into validated (N,) arrays and the set of effects that are on.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from lapsim.errors import VehicleError
from lapsim.model import EFFECT_LIMITS, EFFECT_PARAMETERS, EFFECTS, FIELDS   # the one parameter table

__all__ = ["EFFECT_PARAMETERS", "FLOAT_FIELDS"]

#: Float fields of ``Vehicle`` that ``params`` may override, and their sign constraints.
FLOAT_FIELDS = tuple(f.name for f in FIELDS if f.per_sample)
_POSITIVE = tuple(f.name for f in FIELDS if f.per_sample and f.sign == "> 0")
_NON_NEGATIVE = tuple(f.name for f in FIELDS if f.per_sample and f.sign == ">= 0")

# Value of a parameter when its effect is on but the parameter is not given ...
_NEUTRAL = {row.key: float(row.neutral) for row in EFFECTS if isinstance(row.neutral, (int, float))}
# ... and those whose neutral value is a field of the vehicle (per sample).
_NEUTRAL_FIELD = {row.key: row.neutral for row in EFFECTS if isinstance(row.neutral, str)}


def _fail(key: str, problem: str) -> VehicleError:
    return VehicleError(f"qss parameter {key!r} {problem}")


def resolve_params(vehicle, params: Mapping | None) -> tuple[int, dict[str, np.ndarray], set[str]]:
    """Every per-sample value as an (N,) float array, validated; plus the effects that are on."""
    params = {} if params is None else params
    if not isinstance(params, Mapping):
        raise VehicleError(f"qss params must be a mapping of name -> values (got {type(params).__name__})")
    arrays: dict[str, np.ndarray] = {}
    n = None
    first = None
    for key, raw in params.items():
        if not isinstance(key, str):
            raise VehicleError(f"qss parameter names must be strings (got {key!r})")
        if "." in key:
            effect, param = key.split(".", 1)
            if effect not in EFFECT_PARAMETERS or param not in EFFECT_PARAMETERS[effect]:
                raise _fail(key, "is not an effect parameter (known: "
                            + ", ".join(f"{e}.{p}" for e, ps in EFFECT_PARAMETERS.items() for p in ps) + ")")
        elif key not in FLOAT_FIELDS:
            raise _fail(key, f"is not a float field of Vehicle (known: {', '.join(FLOAT_FIELDS)})")
        try:
            arr = np.asarray(raw, dtype=float)
        except (TypeError, ValueError):
            raise _fail(key, f"must be numbers (got {type(raw).__name__})") from None
        if arr.ndim > 1:
            raise _fail(key, f"must be a scalar or a 1-D array (got shape {arr.shape})")
        if arr.ndim == 1:
            if arr.size == 0:
                raise _fail(key, "is an empty array")
            if n is None:
                n, first = arr.size, key
            elif arr.size != n:
                raise _fail(key, f"has {arr.size} values but {first!r} has {n}: all arrays must have the same length")
        arrays[key] = arr
    n = 1 if n is None else n

    values: dict[str, np.ndarray] = {}
    for name in FLOAT_FIELDS:
        if name in arrays:
            values[name] = np.broadcast_to(arrays[name], (n,)).astype(float)
        else:
            values[name] = np.full(n, float(getattr(vehicle, name)))

    effects_in = getattr(vehicle, "effects", None) or {}
    on: set[str] = set()
    for effect, names in EFFECT_PARAMETERS.items():
        given = effect in effects_in
        if given or any(f"{effect}.{p}" in arrays for p in names):
            on.add(effect)
            for p in names:
                key = f"{effect}.{p}"
                if key in arrays:
                    values[key] = np.broadcast_to(arrays[key], (n,)).astype(float)
                elif given and p in effects_in[effect]:
                    values[key] = np.full(n, float(effects_in[effect][p]))
                elif key == "traction_limit.cg_height_m" and getattr(vehicle, "chassis", None) is not None:
                    values[key] = np.full(n, float(vehicle.chassis.cg_height))
                elif key in _NEUTRAL:
                    values[key] = np.full(n, _NEUTRAL[key])
                elif key in _NEUTRAL_FIELD:
                    values[key] = values[_NEUTRAL_FIELD[key]].copy()
                else:
                    raise _fail(key, "is missing")
    unknown = set(effects_in) - set(EFFECT_PARAMETERS)
    if unknown:
        raise VehicleError(f"qss: vehicle effect {sorted(unknown)[0]!r} is not a known effect "
                           f"(known: {', '.join(EFFECT_PARAMETERS)})")

    # Validation, on the values actually used (vehicle values included: a stand-in may be unchecked).
    for key, arr in values.items():
        if key == "cornering_drag.cornering_stiffness_n_per_rad":
            bad = np.isnan(arr) | (arr == -np.inf)
        else:
            bad = ~np.isfinite(arr)
        if bad.any():
            raise _fail(key, f"must be finite (got {arr[bad][0]!r} at sample {int(np.argmax(bad))})")
    for key in _POSITIVE:
        _check(values, key, "> 0", values[key] > 0)
    for key in _NON_NEGATIVE:
        _check(values, key, ">= 0", values[key] >= 0)
    eta = values["driveline_efficiency"]
    _check(values, "driveline_efficiency", "in (0, 1]", (eta > 0) & (eta <= 1))
    for key, (text, test) in EFFECT_LIMITS.items():  # everything must also be finite
        if key in values:
            _check(values, key, text, test(values[key]))
    w0 = float(vehicle.engine_speed_table[0])
    _check(values, "rev_limit", f"above the first table speed {w0!r} rad/s", values["rev_limit"] > w0)
    _check(values, "shift_speed", "above the first table speed and <= rev_limit",
           (values["shift_speed"] > w0) & (values["shift_speed"] <= values["rev_limit"]))
    if "traction_limit" in on and getattr(vehicle, "chassis", None) is None:
        raise VehicleError("qss: effect 'traction_limit' needs vehicle.chassis (wheelbase and weight distribution)")
    drive = getattr(vehicle, "drive", "FWD")
    if drive not in ("FWD", "RWD", "AWD"):
        raise VehicleError(f"qss: vehicle.drive must be FWD, RWD or AWD (got {drive!r})")
    return n, values, on


def _check(values, key, text, ok) -> None:
    if not np.all(ok):
        i = int(np.argmin(ok))
        raise _fail(key, f"must be {text} (got {values[key][i]!r} at sample {i})")
