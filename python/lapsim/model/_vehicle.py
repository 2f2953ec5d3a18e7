"""Point-mass vehicle parameters (paper section 2.2-2.5) and their TOML files.

Inside the program everything is SI (engine speeds in rad/s); the TOML file carries unit
suffixes and gives engine speeds in rpm, which are converted here and nowhere else.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import tomllib
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lapsim._io import atomic_write_text
from lapsim.errors import VehicleError
from lapsim.units import KMH
from ._params import EFFECTS, FIELDS, effect_parameters

__all__ = [
    "Chassis",
    "Vehicle",
    "EFFECT_PARAMETERS",
    "EXAMPLE_VEHICLE",
    "load_vehicle",
    "save_vehicle",
    "vehicle_from_dict",
    "vehicle_to_dict",
    "plausibility_warnings",
    "top_speed_estimate",
]

EXAMPLE_VEHICLE = Path(__file__).resolve().parents[1] / "data" / "touring_car.toml"

DRIVES = ("FWD", "RWD", "AWD")
MAX_GEARS = 6           # the FMU interface has six gear slots
MAX_TABLE_POINTS = 16   # ... and a 16-point full-load torque table

# Physical range of a car.  Outside the hard range a value is impossible and an error (a 1e-6 kg
# car gave a 922,360 s lap); outside the soft range it is implausible and only a warning.
MASS_RANGE_KG = (20.0, 100_000.0)              # impossible outside (identify uses it too)
PLAUSIBLE_MASS_KG = (100.0, 5_000.0)           # a kart with its driver .. a heavy truck
PLAUSIBLE_TORQUE_PER_LITRE = 250.0             # N m/L: turbocharged race engines reach ~200
PLAUSIBLE_POWER_PER_MASS = 1_200.0             # W/kg: a Formula 1 car with its driver is ~1,000
PLAUSIBLE_FRICTION = 2.5                       # tyre mu: slicks ~1.7 (downforce is a separate effect)
PLAUSIBLE_BRAKE_G = (0.3, 5.0)                 # brake force / (m g)
PLAUSIBLE_WHEEL_RADIUS_M = (0.1, 0.6)
MIN_PLAUSIBLE_TOP_SPEED = 40.0 / KMH           # m/s

#: the car's local gravity, m/s^2 (a physical input, not the unit g: lapsim.units.G0); a vehicle
#: file does not set it
DEFAULT_GRAVITY = 9.81

# Derived from the one parameter table (model._params): effect name -> its parameters in the
# contract's order; the bounds that keep an effect meaningful (a division by zero, negative
# inertia...); vehicle field -> (TOML section, TOML key, file units per SI unit).
EFFECT_PARAMETERS: dict[str, tuple[str, ...]] = effect_parameters()
EFFECT_LIMITS = {row.key: row.bound for row in EFFECTS if row.bound is not None}
_FILE_KEYS: dict[str, tuple[str, str, float]] = {
    f.name: (f.section, f.key, f.file_scale) for f in FIELDS if f.section is not None}
_SECTIONS = ("vehicle", "aero", "tyres", "powertrain", "brakes", "chassis", "effects")
_OPTIONAL_SECTIONS = ("chassis", "effects")
_STRING_FIELDS = ("name", "drive")
_LIST_FIELDS = ("gear_ratios", "engine_speed_table", "engine_torque_table")
_OPTIONAL_FIELDS = ("engine_displacement",)   # may be absent from a file; None then
_CHASSIS_FIELDS = ("cg_height", "wheelbase", "front_weight_fraction")


@dataclass(frozen=True)
class Chassis:
    """Static geometry needed by load-transfer effects."""

    cg_height: float              # m
    wheelbase: float              # m
    front_weight_fraction: float  # 0..1, static


@dataclass(frozen=True)
class Vehicle:
    """The paper's point-mass car; every value SI, validated on construction."""

    name: str
    mass: float
    drive: str
    drag_coefficient: float
    frontal_area: float
    air_density: float
    friction_coefficient: float
    wheel_radius: float
    rolling_resistance_u0: float
    rolling_resistance_u1: float
    driveline_efficiency: float
    final_drive_ratio: float
    gear_ratios: tuple[float, ...]
    engine_speed_table: tuple[float, ...]
    engine_torque_table: tuple[float, ...]
    rev_limit: float
    shift_speed: float
    max_brake_force: float
    gravity: float = DEFAULT_GRAVITY
    chassis: Chassis | None = None
    # hash=False: a frozen dataclass hashes its fields and a dict cannot be hashed.
    effects: Mapping[str, Mapping[str, float]] = field(default_factory=dict, hash=False)
    engine_displacement: float | None = None   # m^3, optional: only the plausibility check uses it

    def __post_init__(self):
        # Normalise numbers to float and sequences to tuples, so that a vehicle built from
        # lists, arrays or numpy scalars equals the same vehicle loaded from a file.
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name in _LIST_FIELDS:
                if isinstance(value, (str, bytes, Mapping)) or not hasattr(value, "__iter__"):
                    raise VehicleError(f"vehicle {self.name!r}: {f.name} must be a list of numbers")
                object.__setattr__(self, f.name, tuple(_as_float(x) for x in value))
            elif f.name not in ("name", "drive", "chassis", "effects") and value is not None:
                object.__setattr__(self, f.name, _as_float(value))
        if not isinstance(self.effects, Mapping) or not all(
            isinstance(p, Mapping) for p in self.effects.values()
        ):
            raise VehicleError(f"vehicle {self.name!r}: effects must map names to parameter tables")
        object.__setattr__(
            self, "effects", {k: {p: _as_float(x) for p, x in v.items()} for k, v in self.effects.items()}
        )
        values = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        where = _Where(f"vehicle {self.name!r}", file_layout=False)
        _clamp_shift_speed(values, where)
        object.__setattr__(self, "shift_speed", values["shift_speed"])
        _check_values(values, where)

    def with_params(self, **changes) -> "Vehicle":
        """Copy with fields changed; ``"effect.param"`` keys (use ``**{...}``) set effect parameters."""
        base = changes.pop("effects", self.effects)
        if not isinstance(base, Mapping):
            raise VehicleError(f"vehicle {self.name!r}: effects must map names to parameter tables")
        effects = {k: dict(v) if isinstance(v, Mapping) else v for k, v in base.items()}
        plain = {}
        for key, value in changes.items():
            if "." in key:
                effect, param = key.split(".", 1)
                effects.setdefault(effect, {})[param] = value
            elif key in _FIELD_NAMES:
                plain[key] = value
            else:
                raise VehicleError(f"vehicle {self.name!r}: unknown vehicle parameter {key!r}")
        if effects != self.effects:
            plain["effects"] = effects
        return dataclasses.replace(self, **plain)

    def engine_torque(self, engine_speed) -> np.ndarray:
        """Full-load torque [N m] at ``engine_speed`` [rad/s], linear, held constant past the table."""
        return np.interp(engine_speed, self.engine_speed_table, self.engine_torque_table)

    @property
    def overall_ratios(self) -> np.ndarray:
        """Engine-to-wheel ratio of every gear (gearbox times final drive)."""
        return np.asarray(self.gear_ratios) * self.final_drive_ratio


def _as_float(x):
    """float(x) for real numbers; anything else is left for the validation to report."""
    if isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, (bool, np.bool_)):
        return float(x)
    return x


_FIELD_NAMES = {f.name for f in dataclasses.fields(Vehicle)} - {"effects"}


# --------------------------------------------------------------------------- validation


@dataclass
class _Where:
    """Names a value either by its TOML key (file context) or by its field (Python context)."""

    source: str
    file_layout: bool

    def key(self, name: str) -> str:
        if not self.file_layout:
            return name
        if name not in _FILE_KEYS:  # an effect or "effect.param"
            return f"[effects] {name}"
        section, key, _ = _FILE_KEYS[name]
        return f"[{section}] {key}"

    def shown(self, name: str, value: float) -> str:
        """A value in the units the reader wrote it in."""
        scale = _FILE_KEYS[name][2] if self.file_layout and name in _FILE_KEYS else 1.0
        return f"{value * scale:g}" if scale != 1.0 else repr(value)

    def fail(self, name: str, problem: str) -> VehicleError:
        return VehicleError(f"{self.source}: {self.key(name)} {problem}")


def _clamp_shift_speed(v: dict, where: _Where) -> None:
    """A shift speed past the rev limit can never be reached: clamp it there, with a warning."""
    rev, shift = v.get("rev_limit"), v.get("shift_speed")
    if isinstance(rev, float) and isinstance(shift, float) and math.isfinite(shift) and shift > rev:
        warnings.warn(f"{where.source}: {where.key('shift_speed')} {where.shown('shift_speed', shift)} is above "
                      f"{where.key('rev_limit')} {where.shown('rev_limit', rev)}; clamped to the rev limit",
                      UserWarning, stacklevel=4)
        v["shift_speed"] = rev


def _check_values(v: dict, where: _Where) -> None:
    """Physical sanity of SI values; raises VehicleError naming the first bad key."""

    def number(name, value=None):
        value = v[name] if value is None else value
        if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
            raise where.fail(name, f"must be a number (got {value!r})")
        if not math.isfinite(value):
            raise where.fail(name, f"must be finite (got {value!r})")
        return float(value)

    def positive(name):
        if not number(name) > 0:
            raise where.fail(name, f"must be > 0 (got {where.shown(name, v[name])})")

    def non_negative(name):
        if not number(name) >= 0:
            raise where.fail(name, f"must be >= 0 (got {where.shown(name, v[name])})")

    if not isinstance(v["name"], str) or not v["name"].strip():
        raise where.fail("name", f"must be a non-empty string (got {v['name']!r})")
    if v["drive"] not in DRIVES:
        raise where.fail("drive", f"must be one of {', '.join(DRIVES)} (got {v['drive']!r})")
    for name in ("mass", "frontal_area", "air_density", "friction_coefficient", "wheel_radius",
                 "final_drive_ratio", "max_brake_force", "gravity", "rev_limit", "shift_speed"):
        positive(name)
    for name in ("drag_coefficient", "rolling_resistance_u0", "rolling_resistance_u1"):
        non_negative(name)
    eta = number("driveline_efficiency")
    if not 0 < eta <= 1:
        raise where.fail("driveline_efficiency", f"must be in (0, 1] (got {eta!r})")

    gears = [number("gear_ratios", g) for g in v["gear_ratios"]]
    if not 1 <= len(gears) <= MAX_GEARS:
        raise where.fail("gear_ratios", f"must list 1 to {MAX_GEARS} gears (got {len(gears)})")
    for i, g in enumerate(gears):
        if not g > 0:
            raise where.fail("gear_ratios", f"must all be > 0 (gear {i + 1} is {g!r})")
    for i in range(1, len(gears)):
        if not gears[i] < gears[i - 1]:
            raise where.fail("gear_ratios", f"must decrease strictly from first gear up "
                                            f"(gear {i} is {gears[i - 1]!r}, gear {i + 1} is {gears[i]!r})")

    speeds = [number("engine_speed_table", w) for w in v["engine_speed_table"]]
    torques = [number("engine_torque_table", t) for t in v["engine_torque_table"]]
    if len(speeds) != len(torques):
        raise where.fail("engine_torque_table", f"has {len(torques)} values but "
                         f"{where.key('engine_speed_table')} has {len(speeds)}")
    if not 2 <= len(speeds) <= MAX_TABLE_POINTS:
        raise where.fail("engine_speed_table",
                         f"must have 2 to {MAX_TABLE_POINTS} points (got {len(speeds)})")
    if speeds[0] < 0:
        raise where.fail("engine_speed_table",
                         f"must be >= 0 (got {where.shown('engine_speed_table', speeds[0])})")
    for i in range(1, len(speeds)):
        if not speeds[i] > speeds[i - 1]:
            raise where.fail("engine_speed_table", f"must increase strictly (point {i} is "
                             f"{where.shown('engine_speed_table', speeds[i - 1])}, point {i + 1} is "
                             f"{where.shown('engine_speed_table', speeds[i])})")
    for i, t in enumerate(torques):
        if t < 0:
            raise where.fail("engine_torque_table", f"must be >= 0 at full load (point {i + 1} is {t!r})")
    # The rev limit may lie past the table end (torque is held there), but not before its start.
    if not v["rev_limit"] > speeds[0]:
        raise where.fail("rev_limit", f"must be above the first table speed "
                         f"{where.shown('rev_limit', speeds[0])} (got {where.shown('rev_limit', v['rev_limit'])})")
    if not v["shift_speed"] <= v["rev_limit"]:
        raise where.fail("shift_speed", f"must be <= {where.key('rev_limit')} (got "
                         f"{where.shown('shift_speed', v['shift_speed'])} > {where.shown('rev_limit', v['rev_limit'])})")
    if not v["shift_speed"] > speeds[0]:
        raise where.fail("shift_speed", f"must be above the first table speed "
                         f"{where.shown('shift_speed', speeds[0])} (got {where.shown('shift_speed', v['shift_speed'])})")

    if v.get("engine_displacement") is not None:
        positive("engine_displacement")
    mass = v["mass"]
    if not MASS_RANGE_KG[0] <= mass <= MASS_RANGE_KG[1]:
        raise where.fail("mass", f"{where.shown('mass', mass)} is not the mass of a car (must be "
                         f"{MASS_RANGE_KG[0]:g} to {MASS_RANGE_KG[1]:g} kg)")
    if max(torques) <= 0:
        raise where.fail("engine_torque_table", "is zero everywhere: the engine cannot move the car")
    launch = max(torques) * gears[0] * v["final_drive_ratio"] * eta / v["wheel_radius"]
    rolling = v["rolling_resistance_u0"] * mass * v["gravity"]
    if not launch > rolling:
        raise where.fail("engine_torque_table", f"peak gives {launch:.4g} N at the wheels in first gear, not "
                         f"more than the rolling resistance {rolling:.4g} N: the car cannot move")
    if _top_speed(v) is None:
        raise where.fail("engine_torque_table", "gives less drive force than the resistance at every speed "
                         "below the rev limit in every gear: no speed is reachable")

    chassis = v["chassis"]
    if chassis is not None:
        if not isinstance(chassis, Chassis):
            raise where.fail("cg_height", f"chassis must be a Chassis (got {chassis!r})")
        cv = {name: getattr(chassis, name) for name in _CHASSIS_FIELDS}
        for name in ("cg_height", "wheelbase"):
            if not number(name, cv[name]) > 0:
                raise where.fail(name, f"must be > 0 (got {cv[name]!r})")
        fraction = number("front_weight_fraction", cv["front_weight_fraction"])
        if not 0 < fraction < 1:
            raise where.fail("front_weight_fraction", f"must be in (0, 1) (got {fraction!r})")

    for effect, params in v["effects"].items():
        if effect not in EFFECT_PARAMETERS:
            raise where.fail(effect, f"is not a known effect (known: {', '.join(EFFECT_PARAMETERS)})")
        expected = EFFECT_PARAMETERS[effect]
        for param in params:
            if param not in expected:
                raise where.fail(f"{effect}.{param}", f"is not a parameter of {effect} "
                                 f"(expected {', '.join(expected)})")
        for param in expected:
            key = f"{effect}.{param}"
            if param not in params:
                raise where.fail(key, "is missing")
            value = number(key, params[param])
            if key in EFFECT_LIMITS and not EFFECT_LIMITS[key][1](value):
                raise where.fail(key, f"must be {EFFECT_LIMITS[key][0]} (got {value!r})")
        if effect == "traction_limit" and chassis is None:
            raise where.fail(effect, "needs a [chassis] section (wheelbase and weight distribution)")


def _top_speed(v: Mapping) -> float | None:
    """Highest speed [m/s] on a flat road, without wind or effects, at which the full-load drive
    force exceeds rolling resistance and drag in some gear at or below the rev limit; None if
    there is none.  ``v`` holds SI values (validated gears and torque table)."""
    speeds = np.asarray(v["engine_speed_table"], float)
    w = np.linspace(speeds[0], v["rev_limit"], 512)
    torque = np.interp(w, speeds, np.asarray(v["engine_torque_table"], float))
    mg = v["mass"] * v["gravity"]
    drag = 0.5 * v["air_density"] * v["drag_coefficient"] * v["frontal_area"]
    ratio = np.asarray(v["gear_ratios"], float)[:, None] * v["final_drive_ratio"]   # (gears, 1)
    road = w * v["wheel_radius"] / ratio                                           # (gears, speeds)
    drive = torque * ratio * v["driveline_efficiency"] / v["wheel_radius"]
    resistance = mg * (v["rolling_resistance_u0"] + v["rolling_resistance_u1"] * road**2) + drag * road**2
    moving = drive > resistance
    return float(road[moving].max()) if moving.any() else None


def top_speed_estimate(vehicle: Vehicle) -> float:
    """Flat-road top speed [m/s] of the full-load curve against rolling resistance and drag, at or
    below the rev limit, on a grid of 512 engine speeds (no effects, no wind)."""
    return float(_top_speed(dataclasses.asdict(vehicle) | {"chassis": None}))


def plausibility_warnings(vehicle: Vehicle, source: str | None = None) -> list[str]:
    """One line per value that is possible but implausible for a car (a 50 kg car, 2000 N m
    from 1.5 L); the values that are impossible never get this far (VehicleError).

    ``source``: the file name; the lines then name the file's keys and units."""
    where = _Where(source or f"vehicle {vehicle.name!r}", file_layout=source is not None)
    out = []

    def say(name, text):
        out.append(f"{where.source}: {where.key(name)} {text}")

    m = vehicle.mass
    if not PLAUSIBLE_MASS_KG[0] <= m <= PLAUSIBLE_MASS_KG[1]:
        say("mass", f"= {m:g} kg is implausible for a car (expected {PLAUSIBLE_MASS_KG[0]:g} to "
                    f"{PLAUSIBLE_MASS_KG[1]:g} kg with the driver)")
    peak_torque = max(vehicle.engine_torque_table)
    if vehicle.engine_displacement is not None:
        litres = vehicle.engine_displacement * 1000.0
        if peak_torque / litres > PLAUSIBLE_TORQUE_PER_LITRE:
            say("engine_torque_table", f"peak {peak_torque:g} N m from {litres:g} L is "
                f"{peak_torque / litres:.0f} N m/L: implausible (race engines reach about 200 N m/L)")
    w = np.linspace(vehicle.engine_speed_table[0], vehicle.rev_limit, 512)
    power = float(np.max(w * vehicle.engine_torque(w)))
    if power / m > PLAUSIBLE_POWER_PER_MASS:
        say("engine_torque_table", f"gives {power / 1000:.0f} kW for {m:g} kg, {power / m:.0f} W/kg: implausible "
                                   f"(a Formula 1 car has about 1000 W/kg)")
    if vehicle.friction_coefficient > PLAUSIBLE_FRICTION:
        say("friction_coefficient", f"= {vehicle.friction_coefficient:g} is implausible for tyres (slicks reach "
                                    f"about 1.7; model downforce with the downforce effect)")
    brake_g = vehicle.max_brake_force / (m * vehicle.gravity)
    if not PLAUSIBLE_BRAKE_G[0] <= brake_g <= PLAUSIBLE_BRAKE_G[1]:
        say("max_brake_force", f"= {vehicle.max_brake_force:g} N is {brake_g:.2g} g for {m:g} kg: implausible "
                               f"(expected {PLAUSIBLE_BRAKE_G[0]:g} to {PLAUSIBLE_BRAKE_G[1]:g} g)")
    r = vehicle.wheel_radius
    if not PLAUSIBLE_WHEEL_RADIUS_M[0] <= r <= PLAUSIBLE_WHEEL_RADIUS_M[1]:
        say("wheel_radius", f"= {r:g} m is implausible for a car wheel (expected {PLAUSIBLE_WHEEL_RADIUS_M[0]:g} "
                            f"to {PLAUSIBLE_WHEEL_RADIUS_M[1]:g} m)")
    inertia = vehicle.effects.get("rotating_inertia")
    if inertia:
        # equivalent translating mass of the wheels and of the engine in first gear
        ratio = vehicle.gear_ratios[0] * vehicle.final_drive_ratio
        equivalent = (inertia["wheel_inertia_kg_m2"] + inertia["engine_inertia_kg_m2"] * ratio**2) / r**2
        if equivalent > m:
            say("rotating_inertia", f"adds {equivalent:.0f} kg of equivalent mass in first gear, more than the "
                                    f"car's {m:g} kg: implausible inertias")
    top = top_speed_estimate(vehicle)
    if top < MIN_PLAUSIBLE_TOP_SPEED:
        say("engine_torque_table", f"gives a top speed of only {top * KMH:.0f} km/h on a flat road: implausible "
                                   f"for a racing car")
    return out


# --------------------------------------------------------------------------- dict <-> Vehicle


def vehicle_from_dict(data: dict, source: str = "<dict>") -> Vehicle:
    """Vehicle from the TOML layout (as parsed by tomllib); rpm become rad/s."""
    where = _Where(source, file_layout=True)
    if not isinstance(data, Mapping):
        raise VehicleError(f"{source}: expected a table of sections, got {type(data).__name__}")
    for section in data:
        if section not in _SECTIONS:
            raise VehicleError(f"{source}: unknown section [{section}] (expected one of {', '.join(_SECTIONS)})")
        if not isinstance(data[section], Mapping):
            raise VehicleError(f"{source}: [{section}] must be a table (got {data[section]!r})")

    values: dict = {}
    chassis_present = "chassis" in data
    for section in _SECTIONS[:-1]:
        if section not in data:
            if section in _OPTIONAL_SECTIONS:
                continue
            raise VehicleError(f"{source}: missing section [{section}]")
        table = data[section]
        fields = [f for f, (sec, _, _) in _FILE_KEYS.items() if sec == section]
        keys = {_FILE_KEYS[f][1]: f for f in fields}
        for key in table:
            if key not in keys:
                raise VehicleError(f"{source}: [{section}] unknown key {key!r} (expected {', '.join(keys)})")
        for key, name in keys.items():
            if key not in table:
                if name in _OPTIONAL_FIELDS:
                    values[name] = None
                    continue
                raise where.fail(name, "is missing")
            values[name] = _parse_value(name, table[key], where)

    effects = data.get("effects", {})
    parsed_effects = {}
    for effect, params in effects.items():
        if not isinstance(params, Mapping):
            raise where.fail(effect, f"must be a table of parameters, e.g. {{ ... }} (got {params!r})")
        parsed_effects[effect] = dict(params)
    values["effects"] = parsed_effects
    values["chassis"] = (Chassis(*(values.pop(n) for n in _CHASSIS_FIELDS)) if chassis_present else None)
    values["gravity"] = DEFAULT_GRAVITY

    # Same checks as Vehicle.__post_init__, but with the file's key names and units in the message.
    _clamp_shift_speed(values, where)
    _check_values(values, where)
    return Vehicle(**values)


def _parse_value(name: str, raw, where: _Where):
    """Type check one TOML value and convert it to SI."""
    scale = _FILE_KEYS[name][2]
    if name in _STRING_FIELDS:
        if not isinstance(raw, str):
            raise where.fail(name, f"must be a string (got {raw!r})")
        return raw

    def as_number(x):
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            raise where.fail(name, f"must be {'a list of numbers' if name in _LIST_FIELDS else 'a number'} "
                                   f"(got {x!r}{' in the list' if name in _LIST_FIELDS else ''})")
        if not math.isfinite(x):
            raise where.fail(name, f"must be finite (got {x!r})")
        return float(x) / scale

    if name in _LIST_FIELDS:
        if not isinstance(raw, list):
            raise where.fail(name, f"must be a list of numbers (got {raw!r})")
        return tuple(as_number(x) for x in raw)
    return as_number(raw)


def vehicle_to_dict(v: Vehicle) -> dict:
    """The TOML layout of ``v`` (inverse of :func:`vehicle_from_dict`); rad/s become rpm."""
    out: dict = {}
    for name, (section, key, scale) in _FILE_KEYS.items():
        if section == "chassis":
            continue
        value = getattr(v, name)
        if value is None and name in _OPTIONAL_FIELDS:
            continue
        if name in _LIST_FIELDS:
            value = [_to_file_units(x, scale) for x in value]
        elif name not in _STRING_FIELDS:
            value = _to_file_units(value, scale)
        out.setdefault(section, {})[key] = value
    if v.chassis is not None:
        out["chassis"] = {_FILE_KEYS[n][1]: float(getattr(v.chassis, n)) for n in _CHASSIS_FIELDS}
    if v.effects:
        out["effects"] = {k: dict(p) for k, p in v.effects.items()}
    return out


def _to_file_units(si: float, scale: float) -> float:
    """Shortest decimal in file units that converts back to exactly ``si`` (7500 rpm, not 7500.000000000001)."""
    if scale == 1.0:
        return float(si)
    exact = si * scale
    for digits in range(6, 18):
        candidate = float(f"{exact:.{digits}g}")
        if candidate / scale == si:
            return candidate
    return exact


# --------------------------------------------------------------------------- files


def load_vehicle(path: str | os.PathLike) -> Vehicle:
    """Read and validate a vehicle TOML file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise VehicleError(f"{path}: vehicle file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise VehicleError(f"{path}: cannot read vehicle file ({exc})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        detail = str(exc).replace("\n", " ")
        raise VehicleError(f"{path.name}: not valid TOML: {detail}") from None
    return vehicle_from_dict(data, source=path.name)


def save_vehicle(v: Vehicle, path: str | os.PathLike) -> Path:
    """Write ``v`` as TOML (atomically) and return the path."""
    return atomic_write_text(path, dumps_toml(vehicle_to_dict(v)))


def dumps_toml(data: dict) -> str:
    """TOML text for the vehicle layout: tables of scalars and lists, effects as inline tables."""
    lines = ["# lapsim vehicle file: SI units except engine speeds in rpm"]
    for section, table in data.items():
        lines += ["", f"[{section}]"]
        for key, value in table.items():
            lines.append(f"{_toml_key(key)} = {_toml_value(value)}")
    return "\n".join(lines) + "\n"


def _toml_key(key: str) -> str:
    bare = key and all(c.isascii() and (c.isalnum() or c in "_-") for c in key)
    return key if bare else json.dumps(key)


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)  # JSON string escapes are valid TOML basic-string escapes
    if isinstance(value, (int, float)):
        if not math.isfinite(value):
            raise VehicleError(f"cannot write non-finite value {value!r} to TOML")
        return repr(float(value))
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in value) + "]"
    if isinstance(value, Mapping):
        return "{ " + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in value.items()) + " }"
    raise VehicleError(f"cannot write {type(value).__name__} value {value!r} to TOML")
