"""Driver controllers that step the car FMU (``lapsim.solvers.fmu._runtime``) in closed loop.

The driver is the seed paper's: wide-open throttle until it must brake, braking that
follows the friction-circle braking curve to reach each apex at its limit speed, and
upshifts at the vehicle's shift speed or on entering the rev limiter's band (the gear rule
and the full-load force are ``lapsim.model``'s powertrain rule's, the quasi-steady solver's, so the two
solvers drive the same lap). Discrete decisions (gear, throttle, brake) live here, outside
the FMU. A lap that stops making progress, or falls far behind the quasi-steady lap, is
stopped with an error that says where and why (:class:`StuckLapError`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from lapsim.model import EFFECTS  # the one parameter table
from lapsim.model import GearRule, limiter_band  # the powertrain rule
from lapsim.model import grip_coefficients, longitudinal_grip  # the grip rule
from lapsim.build import EXTENDED_MODEL, default_fmu_path
from lapsim.errors import LapsimError
from lapsim.model import best_gear, select_gear  # noqa: F401  (the driver's gear rule)
from lapsim.solvers.fmu._runtime import CarFmu, fmu_parameters
from lapsim.solvers.qss import LapResult, solve_qss
from lapsim.units import KMH, RPM

CONTROL_STEP = 0.01  # s; the control loop runs at 100 Hz


@dataclass
class DriveResult:
    table: pd.DataFrame  # t, s, v, a_x, gear, engine_speed, throttle, brake_force, ...

    def time_to_speed(self, speed: float) -> float | None:
        """First time the car reaches ``speed`` (m/s), interpolated; None if never."""
        t, v = self.table["t"].to_numpy(), self.table["v"].to_numpy()
        above = np.flatnonzero(v >= speed)
        if not above.size:
            return None
        k = above[0]
        if k == 0:
            return float(t[0])
        return float(np.interp(speed, [v[k - 1], v[k]], [t[k - 1], t[k]]))

    @property
    def top_speed(self) -> float:
        return float(self.table["v"].max())


def _record(rows, time, outputs, gear, throttle, brake, lateral=0.0):
    rows.append((time, outputs["s"], outputs["v"], outputs["a_x"], lateral, gear, outputs["engine_speed"],
                 throttle, brake, outputs["engine_torque"], outputs["traction_force"],
                 outputs["drag_force"], outputs["rolling_force"]))


_COLUMNS = ["t", "s", "v", "a_x", "a_y", "gear", "engine_speed", "throttle", "brake_force",
            "engine_torque", "traction_force", "drag_force", "rolling_force"]


def accelerate(car: CarFmu, vehicle, duration: float = 90.0, v0: float = 0.0) -> DriveResult:
    """Standing start at wide-open throttle, shifting at the vehicle's shift speed."""
    rows = []
    gear = 1
    rule = GearRule(vehicle, limiter_band(car.path))
    with car.session(fmu_parameters(vehicle), v0=v0) as session:
        steps = int(round(duration / CONTROL_STEP))
        for k in range(steps + 1):
            outputs = session.outputs()
            gear = rule.select(outputs["v"], gear, may_downshift=False)
            session.set_inputs(1.0, 0.0, gear)
            _record(rows, session.time, outputs, gear, 1.0, 0.0)
            if k < steps:
                session.advance((k + 1) * CONTROL_STEP)
    return DriveResult(pd.DataFrame(rows, columns=_COLUMNS))


# --------------------------------------------------------------------------- lap driver

# Vehicle effects that the ExtendedCar FMU carries as parameters (the one parameter table):
# effect.param -> (FMU name, SI -> FMU conversion).
_FMU_EFFECT_PARAMETERS = {row.key: row.fmu for row in EFFECTS if row.fmu is not None}


def extended_parameters(vehicle) -> dict[str, float]:
    """FMU start values for the ExtendedCar: the base set plus the vehicle's effects."""
    values = fmu_parameters(vehicle)
    for effect, params in vehicle.effects.items():
        for name, value in params.items():
            key = f"{effect}.{name}"
            if key in _FMU_EFFECT_PARAMETERS:
                fmu_name, convert = _FMU_EFFECT_PARAMETERS[key]
                values[fmu_name] = convert(float(value))
    return values


def _effect(vehicle, effect: str, name: str, default: float) -> float:
    return float(vehicle.effects.get(effect, {}).get(name, default))


# Effects that only limit acceleration; the braking curve ignores them.
_FORWARD_ONLY_EFFECTS = ("power_loss", "shift_time", "traction_limit", "rotating_inertia")


def braking_curve(track, vehicle) -> np.ndarray:
    """The fastest speed profile the tyres allow: corner limits and friction-circle braking.

    It is the quasi-steady lap of the same car with an engine that never limits, so the
    forward pass is grip-limited only; a real car at full throttle stays under it until it
    must brake, which is when the driver starts to follow it.
    """
    effects = {k: v for k, v in vehicle.effects.items() if k not in _FORWARD_ONLY_EFFECTS}
    unlimited = vehicle.with_params(
        engine_torque_table=tuple(1e3 * t for t in vehicle.engine_torque_table), effects=effects
    )
    # An open track's start is no speed limit for the tyres (the car's own start speed is).
    v_start = None if track.closed else 1e3
    return solve_qss(track, unlimited, v_start=v_start).table["v"].to_numpy()


class _Plan:
    """What the driver knows before the lap: the track ahead and its braking curve."""

    def __init__(self, track, vehicle):
        self.track = track
        self.length = track.length
        self.s = np.append(track.s, self.length) if track.closed else track.s
        self.curvature = self._extend(track.curvature)
        self.braking = self._extend(braking_curve(track, vehicle))
        self.grade_on = "grade" in vehicle.effects
        scale = _effect(vehicle, "grade", "elevation_scale", 1.0)
        self.grade = self._extend(np.arctan(scale * track.grade())) if self.grade_on else None
        self.heading = self._extend(np.unwrap(track.heading())) if "wind" in vehicle.effects else None

        # The track's grid is uniform: look-ups by index (np.interp per call costs more than the
        # rest of a control step).
        self.ds = float(track.ds)
        self.uniform = bool(np.allclose(np.diff(self.s), self.ds, rtol=1e-9, atol=1e-9))
        self.last = self.s.size - 2

    def _extend(self, values):
        values = np.asarray(values, dtype=float)
        return (np.append(values, values[0]) if self.track.closed else values).tolist()

    def at(self, s: float, values) -> float:
        """``values`` (a list on the plan's grid) linearly interpolated at distance ``s``."""
        position = s % self.length if self.track.closed else min(max(s, 0.0), self.length)
        if not self.uniform:
            return float(np.interp(position, self.s, values))
        x = position / self.ds
        j = min(int(x), self.last)
        return values[j] + (x - j) * (values[j + 1] - values[j])


def rotating_mass(vehicle, gear: int) -> float:
    """Translational equivalent of the rotating inertias in ``gear`` (textbook Eq. 4.17)."""
    if "rotating_inertia" not in vehicle.effects or gear < 1:
        return 0.0
    ratio = vehicle.gear_ratios[gear - 1] * vehicle.final_drive_ratio
    engine = _effect(vehicle, "rotating_inertia", "engine_inertia_kg_m2", 0.0)
    wheels = _effect(vehicle, "rotating_inertia", "wheel_inertia_kg_m2", 0.0)
    return (wheels + engine * ratio ** 2) / vehicle.wheel_radius ** 2


def _tyre_force_available(vehicle, speed: float, curvature: float, grade: float, braking: bool) -> float:
    """Longitudinal tyre force left on the friction circle (paper Eqs. 4-7, with downforce), or
    on the friction ellipse with the braking or the traction mu (``lapsim.model``'s grip rule)."""
    downforce = 0.5 * vehicle.air_density * _effect(vehicle, "downforce", "cl_a_m2", 0.0) * speed * speed
    normal = vehicle.mass * vehicle.gravity * math.cos(grade) + downforce
    lateral = vehicle.mass * speed * speed * abs(curvature)
    grip = grip_coefficients(vehicle)
    return longitudinal_grip(normal, lateral, grip.lateral, grip.braking if braking else grip.traction,
                             grip.exponent)


def _traction_limit(vehicle, accel: float, grade: float, speed: float) -> float:
    """Driven-axle grip with longitudinal load transfer (textbook Eqs. 4.7-4.8), or inf."""
    if "traction_limit" not in vehicle.effects or vehicle.drive == "AWD" or vehicle.chassis is None:
        return math.inf
    h = _effect(vehicle, "traction_limit", "cg_height_m", vehicle.chassis.cg_height)
    chassis = vehicle.chassis
    downforce = 0.5 * vehicle.air_density * _effect(vehicle, "downforce", "cl_a_m2", 0.0) * speed ** 2
    static = vehicle.mass * vehicle.gravity * math.cos(grade) + downforce
    transfer = vehicle.mass * h * (accel + vehicle.gravity * math.sin(grade)) / chassis.wheelbase
    if vehicle.drive == "FWD":
        load = static * chassis.front_weight_fraction - transfer
    else:
        load = static * (1.0 - chassis.front_weight_fraction) + transfer
    return grip_coefficients(vehicle).traction * max(load, 0.0)


class StuckLapError(LapsimError):
    """The driver stopped a lap that made no progress or fell far behind the quasi-steady lap."""


#: A lap this far behind the quasi-steady lap at the same point (factor on its time, plus a
#: margin for the first seconds) is stuck: the two solvers agree to well under 1 % on a car
#: that can lap at all.
STUCK_TIME_FACTOR = 1.25
STUCK_TIME_MARGIN = 5.0  # s


def _stuck(why: str, s: float, time: float, v: float, gear: int, engine_speed: float, vehicle) -> StuckLapError:
    return StuckLapError(
        f"the driver did not finish the lap: stuck at s = {s:.0f} m, t = {time:.1f} s, {v * KMH:.0f} km/h in gear "
        f"{gear} at {engine_speed / RPM:.0f} rpm (shift {vehicle.shift_speed / RPM:.0f} rpm, rev limit "
        f"{vehicle.rev_limit / RPM:.0f} rpm): {why}")


def drive_lap(track, vehicle, fmu: CarFmu | None = None, *, v0: float | None = None,
              max_time_factor: float = STUCK_TIME_FACTOR, integrator: str = "midpoint") -> "LapResult":
    """One flying lap of ``track`` by the driver in closed loop with the car FMU.

    The start speed is the quasi-steady lap's speed at s = 0, so a closed lap starts as it
    ends. The ExtendedCar FMU is used when the vehicle has effects, else the base car. The FMU
    is integrated with the explicit midpoint rule at the control step (``integrator="cvode"``:
    adaptive BDF, several times slower, for comparison).

    Raises :class:`StuckLapError` (saying where and why) when the car stops, or when the lap
    falls behind ``max_time_factor`` times the quasi-steady lap's time to the same point
    (plus ``STUCK_TIME_MARGIN``): such a lap is a failure, never a result.
    """
    plan = _Plan(track, vehicle)
    extended = bool(vehicle.effects)
    if fmu is None:
        fmu = CarFmu(default_fmu_path(EXTENDED_MODEL) if extended else None)
    rule = GearRule(vehicle, limiter_band(fmu.path))
    parameters = extended_parameters(vehicle) if extended else fmu_parameters(vehicle)
    reference = solve_qss(track, vehicle).table
    if v0 is None:
        v0 = float(reference["v"].iloc[0]) if track.closed else 0.0
    # the quasi-steady time to each point (from a standing start on an open track)
    reference = reference if track.closed or v0 > 0 else solve_qss(track, vehicle, v_start=0.0).table
    ref_s, ref_t = reference["s"].to_numpy(), reference["t"].to_numpy()
    shift_time = _effect(vehicle, "shift_time", "shift_time_s", 0.0)
    mass = vehicle.mass
    overall = (np.asarray(vehicle.overall_ratios) / vehicle.wheel_radius).tolist()   # engine rad/s per m/s
    rows = []
    gear = rule.best(v0)
    shifting_until, accel, check_at = -1.0, 0.0, 1.0
    with fmu.session(parameters, v0=v0, integrator=integrator,
                     max_step=CONTROL_STEP if integrator == "midpoint" else 0.5) as session:
        k = 0
        while True:
            out = session.outputs()
            v, s, time = out["v"], out["s"], session.time
            if s >= plan.length:
                break
            if time >= check_at:             # once a simulated second is enough to see it
                check_at = time + 1.0
                if v < 0.1:
                    raise _stuck("the car has stopped", s, time, v, gear, out["engine_speed"], vehicle)
                allowed = max_time_factor * float(np.interp(s, ref_s, ref_t)) + STUCK_TIME_MARGIN
                if time > allowed:
                    raise _stuck(f"the lap is far slower than the quasi-steady lap allows (which is here at "
                                 f"{np.interp(s, ref_s, ref_t):.1f} s)", s, time, v, gear, out["engine_speed"],
                                 vehicle)
            curvature = plan.at(s, plan.curvature)
            grade = plan.at(s, plan.grade) if plan.grade is not None else 0.0
            extra = {}
            if extended:
                extra = {"curvature": curvature, "road_grade": grade,
                         "heading": plan.at(s, plan.heading) if plan.heading is not None else 0.0}

            # Aim to be on the braking curve at the next control step: far below it this asks
            # for more than the engine has, which is full throttle.
            v_target = plan.at(s + v * CONTROL_STEP, plan.braking)
            accel_wanted = (v_target - v) / CONTROL_STEP
            resistances = out["drag_force"] + out["rolling_force"] + out.get("grade_force", 0.0) + out.get("cornering_force", 0.0)
            wanted = mass * accel_wanted + resistances  # from the tyres, for the chassis

            full = rule.force(v, gear)
            following = wanted < full
            new_gear = rule.select(v, gear, may_downshift=following)
            if new_gear > gear and shift_time > 0.0:
                shifting_until = time + shift_time
            gear = new_gear

            braking = wanted < 0.0
            available = _tyre_force_available(vehicle, v, curvature, grade, braking)
            if v > v_target:
                # Over the curve the friction circle has no braking left (the lateral force
                # grows with the excess speed); the driver trades cornering force to get back
                # on it, as a real one does, rather than run ever faster into the corner.
                available = _tyre_force_available(vehicle, v, 0.0, grade, braking)
            # The rotating parts' share of an acceleration comes from the engine or the brakes,
            # not through the tyre contact (textbook Eq. 4.17).
            rotating = rotating_mass(vehicle, gear) * accel_wanted
            if wanted >= 0.0:
                push = min(wanted, available, _traction_limit(vehicle, accel, grade, v)) + max(rotating, 0.0)
                full = rule.force(v, gear)
                throttle = min(max(push / full, 0.0), 1.0) if full > 0 else 1.0
                brake = 0.0
            else:
                throttle = 0.0
                brake = float(min(min(-wanted, available) - min(rotating, 0.0), vehicle.max_brake_force))
            engaged = 0 if time < shifting_until else gear
            session.set_inputs(throttle, brake, engaged, **extra)
            accel = out["a_x"]
            # the engine speed in the gear now engaged (the outputs were read in the previous one)
            engine = v * overall[engaged - 1] if engaged > 0 else out["engine_speed"]
            rows.append((time, s, v, out["a_x"], v * v * curvature, engaged, engine, throttle, brake,
                         out["engine_torque"], out["traction_force"], out["drag_force"], out["rolling_force"]))
            k += 1
            session.advance(k * CONTROL_STEP)
        last = rows[-1]
        # The lap ends where s crosses the lap length, between the last control step and now.
        lap_time = float(np.interp(plan.length, [last[1], s], [last[0], time]))
    table = pd.DataFrame(rows, columns=_COLUMNS)
    return LapResult(lap_time=lap_time, table=table, method="fmu")


#: An FMU lap further than this from the quasi-steady lap of the same car is a failed check:
#: the two solvers drive the same car with the same powertrain rule and agree to well under
#: 0.1 % on a car that laps normally.
AGREEMENT_TOLERANCE = 0.01


class FmuDisagreementError(LapsimError):
    """The FMU driver lap and the quasi-steady lap of the same car disagree."""


def checked_fmu_lap(track, vehicle, fmu: CarFmu | None = None, *,
                    tolerance: float = AGREEMENT_TOLERANCE) -> "LapResult":
    """:func:`drive_lap`, verified against ``solve_qss`` of the same car and track.

    Raises :class:`FmuDisagreementError` when the lap times differ by more than ``tolerance``
    (relative), and :class:`StuckLapError` when the driver gets stuck: a check that fails is
    reported as a failure, never as a figure.
    """
    fmu_lap = drive_lap(track, vehicle, fmu)
    qss_lap = solve_qss(track, vehicle, v_start=None if track.closed else 0.0)
    difference = (fmu_lap.lap_time - qss_lap.lap_time) / qss_lap.lap_time
    if not abs(difference) <= tolerance:
        raise FmuDisagreementError(
            f"the FMU driver lap ({fmu_lap.lap_time:.3f} s) disagrees with the quasi-steady lap "
            f"({qss_lap.lap_time:.3f} s) of {vehicle.name!r} on {track.name!r} by {100 * difference:+.2f} % "
            f"(more than {100 * tolerance:g} %)")
    return fmu_lap
