"""The one parameter table (lapsim.model.FIELDS and EFFECTS) against what uses it."""

import math
import tomllib

import pytest
from fmpy import read_model_description

from lapsim.build import EXTENDED_MODEL, default_fmu_path
from lapsim.model import (EFFECT_PARAMETERS, EFFECTS, EXAMPLE_TRACK, EXAMPLE_VEHICLE, FIELDS, load_track,
                          load_vehicle)
from lapsim.solvers.fmu import drive_lap
from lapsim.solvers.qss import solve_qss


def test_every_effect_at_its_neutral_values_drives_the_plain_lap():
    # the neutral column is physics, not bookkeeping: an effect at those values changes nothing,
    # in QSS and in the FMU driver lap (an effect whose parameters are required is left out)
    car, track = load_vehicle(EXAMPLE_VEHICLE), load_track(EXAMPLE_TRACK)
    effects = {}
    for row in EFFECTS:
        if row.neutral is not None:
            value = getattr(car, row.neutral) if isinstance(row.neutral, str) else row.neutral
            effects.setdefault(row.effect, {})[row.name] = 1e300 if math.isinf(value) else value
    effects = {e: p for e, p in effects.items() if len(p) == len(EFFECT_PARAMETERS[e])}
    assert len(effects) >= 8
    neutral = car.with_params(effects=effects)
    assert solve_qss(track, neutral).lap_time == pytest.approx(solve_qss(track, car).lap_time, rel=1e-9)
    assert drive_lap(track, neutral).lap_time == pytest.approx(drive_lap(track, car).lap_time, rel=1e-9)


def test_the_fmu_names_in_the_table_are_parameters_of_the_extended_car():
    described = read_model_description(str(default_fmu_path(EXTENDED_MODEL)))
    parameters = {v.name for v in described.modelVariables if v.causality == "parameter"}
    named = {row.fmu[0] for row in EFFECTS if row.fmu is not None}
    assert named and named <= parameters, named - parameters


def test_every_file_key_is_in_the_bundled_vehicle_file_or_optional():
    with open(EXAMPLE_VEHICLE, "rb") as handle:
        data = tomllib.load(handle)
    optional = {"chassis", "engine_displacement"}
    for field in FIELDS:
        if field.section is None or field.section in optional or field.name in optional:
            continue
        assert field.key in data[field.section], (field.name, field.section, field.key)


def test_fit_ranges_hold_their_start_and_bounds_accept_the_neutral_value():
    for row in EFFECTS:
        if row.fit is not None:
            start, low, high, log10 = row.fit
            assert low <= start <= high and (not log10 or low > 0), row.key
        if row.bound is not None and isinstance(row.neutral, float):
            assert row.bound[1](row.neutral), row.key
