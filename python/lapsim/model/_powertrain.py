"""The car's full-load powertrain: wheel force per gear, rev limiter, allowed gears, gear choice.

One rule for every solver and report (the QSS envelope, the FMU driver, the report's G-G
envelope, ``wot`` and ``identify``), so that the quasi-steady lap and the driver lapping the FMU
drive the same car:

* engine speed ``w_e = v i_g i_f / R`` (paper Eq. 3); below the first table speed the first
  torque applies (the clutch slips), past the table end the last one is held;
* full-load wheel force ``F = eta k T(w_e) L(w_e) i_g i_f / R`` with ``k`` the
  ``power_loss.torque_scale`` effect and ``L`` the FMU Engine's rev limiter,
  ``L = clip((w_limit - w_e) / band, 0, 1)``; ``band`` is the FMU's ``rev_limiter_band``
  parameter, read from the FMU itself (:func:`limiter_band`);
* allowed gears: a gear below top up to the *upshift speed* ``min(shift_speed, w_limit - band)``
  (the driver shifts up at ``shift_speed`` or on entering the limiter band, whichever comes
  first, so the limiter never holds a lower gear); top gear up to the rev limit;
* gear choice: the allowed gear with the most wheel force (:func:`best_gear`); the driver moves
  up one gear at a time towards it and, as shift hysteresis, goes down only off full throttle
  and only to a gear whose upshift speed is ``DOWNSHIFT_MARGIN`` above the road speed
  (:func:`select_gear`): a corner taken just under an upshift speed does not make the driver
  shift down and up again at every wiggle of the line.
"""

from __future__ import annotations

import functools
import re
import zipfile
from pathlib import Path
from xml.etree import ElementTree

import numpy as np

from lapsim.build import default_fmu_path
from lapsim.errors import FmuError

__all__ = ["DOWNSHIFT_MARGIN", "GearRule", "LIMITER_BAND_PARAMETER", "limiter_band", "upshift_speed", "gear_torques", "gear_forces",
           "allowed_gears", "full_load_envelope", "full_load_force", "best_gear", "select_gear",
           "wheel_force", "engine_speed_in_gear"]

#: A downshift off full throttle needs the road speed this fraction below the target gear's
#: upshift speed (3 %: about 2 km/h at a 65 km/h hairpin).  Without it a car held at a corner
#: speed just under an upshift point shifts down and up at every wiggle of a line measured
#: by GPS, and with the ``shift_time`` effect every pair costs a shift.
DOWNSHIFT_MARGIN = 0.03

#: The FMU parameter holding the width of the rev limiter's torque ramp [rad/s].
LIMITER_BAND_PARAMETER = "rev_limiter_band"

_MODELICA_CAR = Path(__file__).resolve().parents[3] / "modelica" / "LapSim" / "Vehicles" / "PartialCar.mo"


@functools.lru_cache(maxsize=8)
def _band_from(path: str, stamp: float) -> float:
    with zipfile.ZipFile(path) as archive:
        root = ElementTree.fromstring(archive.read("modelDescription.xml"))
    for var in root.iter():
        if var.get("name") == LIMITER_BAND_PARAMETER and var.get("start") is not None:
            return float(var.get("start"))
    raise FmuError(f"{path}: the FMU has no parameter {LIMITER_BAND_PARAMETER!r} (rebuild it with 'lapsim build-fmu')")


def limiter_band(fmu_path=None) -> float:
    """Width [rad/s] of the rev limiter's ramp: the FMU's ``rev_limiter_band`` start value.

    ``fmu_path`` defaults to the bundled base car FMU; without any FMU file the default of the
    Modelica source (PartialCar.mo) is read instead.
    """
    if fmu_path is None:
        fmu_path = default_fmu_path()
    path = Path(fmu_path)
    if path.is_file():
        return _band_from(str(path), path.stat().st_mtime)
    if _MODELICA_CAR.is_file():
        match = re.search(LIMITER_BAND_PARAMETER + r"\s*=\s*([0-9.eE+-]+)", _MODELICA_CAR.read_text())
        if match:
            return float(match.group(1))
    raise FmuError(f"no FMU at {path} and no Modelica source to read {LIMITER_BAND_PARAMETER!r} from")


def upshift_speed(shift_speed, rev_limit, band: float):
    """Engine speed [rad/s] up to which a gear below top is kept: ``min(shift_speed, rev_limit - band)``.

    Shifting on entering the limiter band means the limiter never holds a lower gear (a
    ``shift_speed`` at the rev limit would otherwise never be reached).
    """
    return np.minimum(np.asarray(shift_speed, dtype=float), np.asarray(rev_limit, dtype=float) - band)


def gear_torques(gearbox_speed, gears, speed_table, torque_table, rev_limit, shift_speed, band):
    """Full-load torque at the gearbox output [N m] per gear, and which gears are allowed.

    ``gearbox_speed`` [rad/s] is ``v i_f / R`` (any shape S; ``rev_limit`` and ``shift_speed``
    broadcast against it); returns two arrays of shape
    S + (n_gears,): ``T(w_e) L(w_e) i_g`` and the allowed mask.  Efficiency, torque scale and
    ``i_f / R`` are left out so that callers can rescale one table per powertrain.
    """
    u = np.asarray(gearbox_speed, dtype=float)[..., None]
    gears = np.asarray(gears, dtype=float)
    rev = np.asarray(rev_limit, dtype=float)[..., None]
    w = u * gears
    limiter = np.clip((rev - w) / band, 0.0, 1.0)
    torque = np.interp(w, speed_table, torque_table) * limiter * gears
    top = np.arange(gears.size) == gears.size - 1
    cap = np.where(top, rev, upshift_speed(shift_speed, rev_limit, band)[..., None])
    allowed = w <= cap * (1.0 + 1e-12)
    return torque, allowed


def _scale(vehicle) -> float:
    effects = dict(getattr(vehicle, "effects", {}) or {})
    return float(effects.get("power_loss", {}).get("torque_scale", 1.0))


def engine_speed_in_gear(vehicle, speed) -> np.ndarray:
    """Engine speed [rad/s] in every gear at road speed ``speed`` [m/s]: shape S + (n_gears,)."""
    return np.asarray(speed, dtype=float)[..., None] * np.asarray(vehicle.overall_ratios) / vehicle.wheel_radius


def gear_forces(vehicle, speed, band: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Full-load wheel force [N] in every gear at ``speed`` [m/s], and the allowed-gear mask."""
    band = limiter_band() if band is None else band
    u = np.asarray(speed, dtype=float) * vehicle.final_drive_ratio / vehicle.wheel_radius
    torque, allowed = gear_torques(u, vehicle.gear_ratios, vehicle.engine_speed_table, vehicle.engine_torque_table,
                                   vehicle.rev_limit, vehicle.shift_speed, band)
    scale = vehicle.driveline_efficiency * _scale(vehicle) * vehicle.final_drive_ratio / vehicle.wheel_radius
    return torque * scale, allowed


def allowed_gears(vehicle, speed, band: float | None = None) -> np.ndarray:
    """Mask of the gears allowed at ``speed`` (shape S + (n_gears,))."""
    return gear_forces(vehicle, speed, band)[1]


def full_load_envelope(vehicle, speed, band: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(largest full-load wheel force [N] over the allowed gears, that gear 1..n) at ``speed``.

    Where no gear is allowed (past the rev limit in top gear) the gear is top and the force 0.
    """
    force, allowed = gear_forces(vehicle, speed, band)
    force = np.where(allowed, force, -1.0)
    gear = np.argmax(force, axis=-1)
    best = np.take_along_axis(force, gear[..., None], axis=-1)[..., 0]
    none = best < 0
    gear = np.where(none, force.shape[-1] - 1, gear)
    return np.where(none, 0.0, best), gear + 1


def full_load_force(vehicle, speed, band: float | None = None) -> np.ndarray:
    """Largest full-load wheel force [N] over the allowed gears at ``speed`` [m/s]."""
    return full_load_envelope(vehicle, speed, band)[0]


def best_gear(vehicle, speed: float, band: float | None = None) -> int:
    """The allowed gear with the most wheel force at ``speed`` (1..n)."""
    return int(full_load_envelope(vehicle, float(speed), band)[1])


def wheel_force(vehicle, speed: float, gear: int, band: float | None = None) -> float:
    """Full-load wheel force [N] in ``gear`` at ``speed``, limiter included (the FMU's thrust)."""
    force, _ = gear_forces(vehicle, float(speed), band)
    return float(force[gear - 1])


def select_gear(vehicle, speed: float, gear: int, may_downshift: bool = True, band: float | None = None) -> int:
    """The driver's next gear from ``gear`` at ``speed``.

    Up one gear when the engine is at or past the upshift speed (``shift_speed``, or the start
    of the limiter band), or when the next gear gives more wheel force; down straight to the
    best gear, but only when ``may_downshift`` (off full throttle: braking or holding a corner
    speed), so a coast after an upshift never triggers a downshift, and only when the engine
    in that gear would be ``DOWNSHIFT_MARGIN`` below its upshift speed (shift hysteresis).
    """
    band = limiter_band() if band is None else band
    n = len(vehicle.gear_ratios)
    up = float(upshift_speed(vehicle.shift_speed, vehicle.rev_limit, band))
    ratios = vehicle.overall_ratios
    w = float(speed) * ratios[min(gear, n) - 1] / vehicle.wheel_radius
    target = best_gear(vehicle, speed, band)
    room = float(speed) * ratios[target - 1] / vehicle.wheel_radius < (1.0 - DOWNSHIFT_MARGIN) * up
    return _next_gear(gear, n, target, w >= up, may_downshift and room)


def _next_gear(gear: int, n: int, target: int, past_upshift: bool, may_downshift: bool) -> int:
    """The shift decision of :func:`select_gear`, given the best gear, the upshift test and
    whether a downshift is allowed (off full throttle, with the hysteresis margin)."""
    if gear < n and (target > gear or past_upshift):
        return gear + 1
    if target < gear and may_downshift:
        return target
    return gear


class GearRule:
    """This module's rule tabulated for a controller that asks it at every step.

    The full-load force per gear comes from :func:`gear_forces` on a road-speed grid of
    ``step`` [m/s] (linear in between: exact on the torque table's straight pieces, within a
    cell of its corners and the limiter's), evaluated in plain floats; the speeds at which
    each gear stops being allowed are exact.
    """

    def __init__(self, vehicle, band: float | None = None, step: float = 0.01):
        band = limiter_band() if band is None else band
        self.band = band
        ratios = np.asarray(vehicle.overall_ratios) / vehicle.wheel_radius   # engine rad/s per m/s
        self.n = ratios.size
        top_speed = vehicle.rev_limit / ratios[-1]
        nodes = int(np.ceil(top_speed / step)) + 2
        force, _ = gear_forces(vehicle, np.arange(nodes + 1) * step, band)
        self._step = step
        self._last = nodes - 1
        self._force = force.T.tolist()                                       # [gear][node]
        up = float(upshift_speed(vehicle.shift_speed, vehicle.rev_limit, band))
        self.upshift_road_speed = (up / ratios).tolist()                    # m/s, per gear (below top)
        self._downshift_below = ((1.0 - DOWNSHIFT_MARGIN) * up / ratios).tolist()  # a downshift into g
        caps = up / ratios
        caps[-1] = vehicle.rev_limit / ratios[-1]
        self._cap = (caps * (1.0 + 1e-12)).tolist()

    def force(self, speed: float, gear: int) -> float:
        """Full-load wheel force [N] in ``gear`` (1..n) at ``speed`` [m/s]."""
        x = speed / self._step
        if x >= self._last:
            return 0.0 if x > self._last + 1 else self._force[gear - 1][self._last]
        j = int(x) if x > 0.0 else 0
        f = self._force[gear - 1]
        return f[j] + (x - j) * (f[j + 1] - f[j])

    def best(self, speed: float) -> int:
        """:func:`best_gear` from the table."""
        best, gear = -1.0, self.n
        for g in range(1, self.n + 1):
            if speed <= self._cap[g - 1]:
                f = self.force(speed, g)
                if f > best:
                    best, gear = f, g
        return gear

    def select(self, speed: float, gear: int, may_downshift: bool = True) -> int:
        """:func:`select_gear` from the table."""
        past = gear < self.n and speed >= self.upshift_road_speed[gear - 1]
        target = self.best(speed)
        room = target == self.n or speed < self._downshift_below[target - 1]
        return _next_gear(gear, self.n, target, past, may_downshift and room)
