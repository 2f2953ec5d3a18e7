"""Driver controllers that step the car FMU (``lapsim.fmu``) in closed loop.

The driver is the seed paper's: wide-open throttle until it must brake, braking that
follows the friction-circle braking curve to reach each apex at its limit speed, and
gear changes at the vehicle's shift speed. Discrete decisions (gear, throttle, brake)
live here, outside the FMU.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from .fmu import CarFmu, fmu_parameters

CONTROL_STEP = 0.01  # s; the control loop runs at 100 Hz
DOWNSHIFT_MARGIN = 0.97  # downshift only when the lower gear lands this far below the shift speed


def engine_speed_in_gear(vehicle, speed: float) -> np.ndarray:
    """Engine speed in every gear at road speed ``speed``, rad/s."""
    return speed * np.asarray(vehicle.overall_ratios) / vehicle.wheel_radius


def select_gear(vehicle, speed: float, gear: int) -> int:
    """Upshift at the shift speed, downshift to the lowest gear that stays below it."""
    n = len(vehicle.gear_ratios)
    engine = engine_speed_in_gear(vehicle, speed)
    below = np.flatnonzero(engine < vehicle.shift_speed)
    target = int(below[0]) + 1 if below.size else n
    if target > gear:
        return gear + 1
    if target < gear and engine[target - 1] < DOWNSHIFT_MARGIN * vehicle.shift_speed:
        return target
    return gear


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
    with car.session(fmu_parameters(vehicle), v0=v0) as session:
        steps = int(round(duration / CONTROL_STEP))
        for k in range(steps + 1):
            outputs = session.outputs()
            gear = select_gear(vehicle, outputs["v"], gear)
            session.set_inputs(1.0, 0.0, gear)
            _record(rows, session.time, outputs, gear, 1.0, 0.0)
            if k < steps:
                session.advance((k + 1) * CONTROL_STEP)
    return DriveResult(pd.DataFrame(rows, columns=_COLUMNS))
