"""The car and the circuit: the one table of the car's parameters (every vehicle field and effect
parameter: unit, file key, bounds, neutral value, FMU name, fit range), the validated vehicle
file (TOML), the powertrain rule (full-load force per gear, limiter, gear choice),
and the track (centre line, curvature, elevation).
"""

from ._vehicle import (
    Chassis,
    EFFECT_LIMITS,
    EFFECT_PARAMETERS,
    EXAMPLE_VEHICLE,
    MASS_RANGE_KG,
    MAX_GEARS,
    MAX_TABLE_POINTS,
    Vehicle,
    dumps_toml,
    load_vehicle,
    plausibility_warnings,
    save_vehicle,
    top_speed_estimate,
    vehicle_from_dict,
    vehicle_to_dict,
)
from ._params import EFFECTS, FIELDS, EffectParameter, Field
from ._grip import GripCoefficients, grip_coefficients, longitudinal_grip, with_grip_scaled
from ._powertrain import (
    DOWNSHIFT_MARGIN,
    LIMITER_BAND_PARAMETER,
    GearRule,
    allowed_gears,
    best_gear,
    engine_speed_in_gear,
    full_load_envelope,
    full_load_force,
    gear_forces,
    gear_torques,
    limiter_band,
    select_gear,
    upshift_speed,
    wheel_force,
)
from ._track import EXAMPLE_TRACK, Track, track_from_segments
from ._geodesy import latlon_from_tangent_plane, local_tangent_plane
from ._closed_line import ClosedLineFit, fit_closed_line, fuse_curvature, remove_lap_drift, smooth_closed_samples
from ._track_lines import elevation_profile, track_from_latlon, track_from_line, track_from_xy
from ._track_files import load_track

__all__ = [
    "EFFECTS",
    "FIELDS",
    "EffectParameter",
    "Field",
    "GripCoefficients",
    "grip_coefficients",
    "longitudinal_grip",
    "with_grip_scaled",

    "LIMITER_BAND_PARAMETER",
    "GearRule",
    "allowed_gears",
    "best_gear",
    "engine_speed_in_gear",
    "full_load_envelope",
    "full_load_force",
    "gear_forces",
    "gear_torques",
    "limiter_band",
    "select_gear",
    "DOWNSHIFT_MARGIN",
    "upshift_speed",
    "wheel_force",

    "Chassis",
    "ClosedLineFit",
    "EFFECT_LIMITS",
    "EFFECT_PARAMETERS",
    "EXAMPLE_TRACK",
    "EXAMPLE_VEHICLE",
    "MASS_RANGE_KG",
    "MAX_GEARS",
    "MAX_TABLE_POINTS",
    "Track",
    "Vehicle",
    "dumps_toml",
    "elevation_profile",
    "fit_closed_line",
    "fuse_curvature",
    "latlon_from_tangent_plane",
    "load_track",
    "load_vehicle",
    "local_tangent_plane",
    "plausibility_warnings",
    "remove_lap_drift",
    "save_vehicle",
    "smooth_closed_samples",
    "top_speed_estimate",
    "track_from_latlon",
    "track_from_line",
    "track_from_segments",
    "track_from_xy",
    "vehicle_from_dict",
    "vehicle_to_dict",
]
