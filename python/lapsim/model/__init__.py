"""The car and the circuit: the validated vehicle file (TOML) with its one table of effect
parameters and bounds, and the track (centre line, curvature, elevation).
"""

from ._vehicle import (
    Chassis,
    EFFECT_LIMITS,
    EFFECT_PARAMETERS,
    EXAMPLE_VEHICLE,
    MAX_GEARS,
    MAX_TABLE_POINTS,
    Vehicle,
    dumps_toml,
    load_vehicle,
    save_vehicle,
    vehicle_from_dict,
    vehicle_to_dict,
)
from ._track import (
    EXAMPLE_TRACK,
    Track,
    latlon_from_tangent_plane,
    load_track,
    local_tangent_plane,
    track_from_latlon,
    track_from_segments,
    track_from_xy,
)

__all__ = [
    "Chassis",
    "EFFECT_LIMITS",
    "EFFECT_PARAMETERS",
    "EXAMPLE_TRACK",
    "EXAMPLE_VEHICLE",
    "MAX_GEARS",
    "MAX_TABLE_POINTS",
    "Track",
    "Vehicle",
    "dumps_toml",
    "latlon_from_tangent_plane",
    "load_track",
    "load_vehicle",
    "local_tangent_plane",
    "save_vehicle",
    "track_from_latlon",
    "track_from_segments",
    "track_from_xy",
    "vehicle_from_dict",
    "vehicle_to_dict",
]
