"""The one table of the car's parameters: every vehicle field and every effect parameter, with its
unit, where it lives in a vehicle file, its bounds, its neutral value, its FMU parameter and its
fit range.

Everything else is derived from these two tables, so that a new parameter is one row:

* :data:`FIELDS`: the vehicle file's sections and keys (``Vehicle`` loading and writing), the
  float fields that ``qss_batch`` may vary per sample and their sign constraints;
* :data:`EFFECTS`: each effect's parameters in the contract's order (``[effects]`` of a vehicle
  file), the bounds that keep an effect meaningful, the value a parameter takes when its effect
  is on but the parameter is not given, the ExtendedCar FMU parameter it sets, and the range that
  ``diagnose`` fits it in.

SI inside: a row's ``file_scale`` converts SI to the file's unit (rpm, litres), ``to_fmu`` SI to
the FMU's.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from lapsim.units import RPM

__all__ = ["Field", "EffectParameter", "FIELDS", "EFFECTS"]


@dataclass(frozen=True)
class Field:
    """A field of ``Vehicle``.

    ``section``/``key``: where a vehicle file holds it; ``file_scale``: file units per SI unit;
    ``per_sample``: a float that ``qss_batch`` may vary; ``sign``: ``"> 0"``, ``">= 0"`` or ``""``
    (checked per sample; the vehicle's own validation has the physical ranges).
    """

    name: str
    unit: str
    section: str | None
    key: str | None
    file_scale: float = 1.0
    per_sample: bool = False
    sign: str = ""


@dataclass(frozen=True)
class EffectParameter:
    """A parameter of an effect in a vehicle file's ``[effects]``.

    ``bound``: (text, check) of the values that keep the effect meaningful, or None;
    ``neutral``: its value when the effect is on and it is not given (a number, the name of the
    vehicle field it copies, or None: required); ``fmu``: (ExtendedCar parameter, SI -> FMU
    conversion) or None; ``fit``: (start, low, high, fit in log10) for ``diagnose``, or None (a
    rule by name); ``held``: a value ``diagnose`` holds it at instead of fitting it.
    """

    effect: str
    name: str
    unit: str
    bound: tuple[str, Callable] | None = None
    neutral: float | str | None = None
    fmu: tuple[str, Callable[[float], float]] | None = None
    fit: tuple[float, float, float, bool] | None = None
    held: float | None = None

    @property
    def key(self) -> str:
        return f"{self.effect}.{self.name}"


def _same(x: float) -> float:
    return x


_POSITIVE = ("> 0", lambda x: x > 0)
_NON_NEGATIVE = (">= 0", lambda x: x >= 0)

FIELDS: tuple[Field, ...] = (
    Field("name", "", "vehicle", "name"),
    Field("mass", "kg", "vehicle", "mass_kg", per_sample=True, sign="> 0"),
    Field("drive", "", "vehicle", "drive"),
    Field("drag_coefficient", "1", "aero", "drag_coefficient", per_sample=True, sign=">= 0"),
    Field("frontal_area", "m2", "aero", "frontal_area_m2", per_sample=True, sign="> 0"),
    Field("air_density", "kg/m3", "aero", "air_density_kg_m3", per_sample=True, sign="> 0"),
    Field("friction_coefficient", "1", "tyres", "friction_coefficient", per_sample=True, sign="> 0"),
    Field("wheel_radius", "m", "tyres", "rolling_radius_m", per_sample=True, sign="> 0"),
    Field("rolling_resistance_u0", "1", "tyres", "rolling_resistance_u0", per_sample=True, sign=">= 0"),
    Field("rolling_resistance_u1", "s2/m2", "tyres", "rolling_resistance_u1_s2_m2", per_sample=True,
          sign=">= 0"),
    Field("driveline_efficiency", "1", "powertrain", "driveline_efficiency", per_sample=True),
    Field("final_drive_ratio", "1", "powertrain", "final_drive_ratio", per_sample=True, sign="> 0"),
    Field("gear_ratios", "1", "powertrain", "gear_ratios"),
    Field("engine_speed_table", "rad/s", "powertrain", "engine_speed_rpm", 1.0 / RPM),
    Field("engine_torque_table", "N m", "powertrain", "engine_torque_nm"),
    Field("rev_limit", "rad/s", "powertrain", "rev_limit_rpm", 1.0 / RPM, per_sample=True, sign="> 0"),
    Field("shift_speed", "rad/s", "powertrain", "shift_rpm", 1.0 / RPM, per_sample=True, sign="> 0"),
    Field("max_brake_force", "N", "brakes", "max_force_n", per_sample=True, sign="> 0"),
    Field("engine_displacement", "m3", "powertrain", "displacement_l", 1000.0),   # litres per m^3
    Field("cg_height", "m", "chassis", "cg_height_m"),
    Field("wheelbase", "m", "chassis", "wheelbase_m"),
    Field("front_weight_fraction", "1", "chassis", "front_weight_fraction"),
    # not in a vehicle file: the car's local gravity (model._vehicle.DEFAULT_GRAVITY)
    Field("gravity", "m/s2", None, None, per_sample=True, sign="> 0"),
)

EFFECTS: tuple[EffectParameter, ...] = (
    EffectParameter("downforce", "cl_a_m2", "m2", neutral=0.0, fmu=("lift_coefficient_area", _same),
                    fit=(0.3, 0.0, 8.0, False)),
    # stiffness-like quantities that span decades are fitted in log10
    EffectParameter("cornering_drag", "cornering_stiffness_n_per_rad", "N/rad", _POSITIVE, math.inf,
                    fmu=("cornering_compliance", lambda x: 1.0 / x), fit=(3e5, 5e3, 1e8, True)),
    EffectParameter("grade", "elevation_scale", "1", neutral=1.0, fit=(0.5, 0.0, 3.0, False)),
    EffectParameter("traction_limit", "cg_height_m", "m", _POSITIVE, fit=(0.4, 0.02, 2.5, False)),
    EffectParameter("rotating_inertia", "engine_inertia_kg_m2", "kg m2", _NON_NEGATIVE, 0.0,
                    fmu=("engine_inertia", _same), fit=(0.05, 0.0, 3.0, False)),
    # the wheels' inertia is not separable from the engine's on one lap (both add mass in
    # acceleration): diagnose holds it at 0 and lets the engine's carry both
    EffectParameter("rotating_inertia", "wheel_inertia_kg_m2", "kg m2", _NON_NEGATIVE, 0.0,
                    fmu=("wheel_inertia", _same), held=0.0),
    EffectParameter("wind", "speed_m_s", "m/s", neutral=0.0, fmu=("wind_speed", _same),
                    fit=(2.0, 0.0, 30.0, False)),
    EffectParameter("wind", "direction_deg", "deg", neutral=0.0,
                    fmu=("wind_direction", lambda x: math.radians(x)), fit=(0.0, -360.0, 360.0, False)),
    EffectParameter("shift_time", "shift_time_s", "s", _NON_NEGATIVE, 0.0, fit=(0.1, 0.0, 1.5, False)),
    EffectParameter("power_loss", "torque_scale", "1", _POSITIVE, 1.0, fmu=("torque_scale", _same),
                    fit=(0.95, 0.3, 1.5, False)),
    EffectParameter("friction_ellipse", "mu_braking", "1", _POSITIVE, "friction_coefficient"),
    EffectParameter("friction_ellipse", "mu_traction", "1", _POSITIVE, "friction_coefficient"),
    EffectParameter("friction_ellipse", "exponent", "1", ("in [1, 10]", lambda x: (x >= 1) & (x <= 10)), 2.0),
)


def effect_parameters() -> dict[str, tuple[str, ...]]:
    """Effect name -> its parameters, in the table's (the contract's) order."""
    out: dict[str, list[str]] = {}
    for row in EFFECTS:
        out.setdefault(row.effect, []).append(row.name)
    return {effect: tuple(names) for effect, names in out.items()}
