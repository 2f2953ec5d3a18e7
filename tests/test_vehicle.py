"""lapsim.model._vehicle: bundled files, TOML round trip, validation messages."""

import dataclasses
import math
import pickle
import tomllib
from pathlib import Path

import numpy as np
import pytest

from lapsim.errors import VehicleError
from lapsim.model import (EXAMPLE_VEHICLE, Chassis, Vehicle, load_vehicle, save_vehicle,
                            vehicle_from_dict, vehicle_to_dict)

DATA = Path(EXAMPLE_VEHICLE).parent
SUPERFJ = DATA / "superfj.toml"
RPM = 2 * math.pi / 60


@pytest.fixture
def raw():
    """The touring car file as tomllib parses it, to be broken by each test."""
    return tomllib.loads(EXAMPLE_VEHICLE.read_text())


def test_touring_car_matches_the_paper():
    v = load_vehicle(EXAMPLE_VEHICLE)
    assert v.drive == "FWD" and 1100 <= v.mass <= 1200
    assert (v.drag_coefficient, v.friction_coefficient, v.driveline_efficiency) == (0.40, 1.20, 0.80)
    assert (v.rolling_resistance_u0, v.rolling_resistance_u1) == (0.015, 7e-6)
    assert len(v.gear_ratios) == 6 and v.chassis is not None and v.effects == {}
    # rpm in the file, rad/s inside: 7500 rpm is 785.398 rad/s.
    assert v.rev_limit == pytest.approx(785.398163, rel=1e-9)
    assert v.shift_speed == pytest.approx(7200 * RPM)
    peak = int(np.argmax(v.engine_torque_table))
    assert v.engine_torque_table[peak] == pytest.approx(230, abs=10)
    assert v.engine_speed_table[peak] / RPM == pytest.approx(5000, abs=500)


def test_superfj_is_a_plausible_formula_car():
    v = load_vehicle(SUPERFJ)
    assert v.drive == "RWD" and v.mass == 490 and len(v.gear_ratios) == 5 and v.effects == {}
    speed, torque = np.array(v.engine_speed_table), np.array(v.engine_torque_table)
    power = speed * torque
    assert power.max() / 1e3 == pytest.approx(88, abs=4)            # ~120 PS
    assert speed[np.argmax(power)] / RPM == pytest.approx(6800, abs=300)
    assert torque.max() == pytest.approx(145, abs=5)
    assert v.rev_limit / RPM == pytest.approx(7200, abs=200)
    # Fuji log: ~209 km/h at ~7050 rpm in top gear.
    top = 7050 * RPM / v.overall_ratios[-1] * v.wheel_radius * 3.6
    assert top == pytest.approx(209, abs=10)


def test_engine_torque_interpolates_and_clamps():
    v = load_vehicle(EXAMPLE_VEHICLE)
    # Table: 1000 rpm -> 140, 1500 -> 160, ..., 7500 -> 180 N m.
    assert v.engine_torque(1250 * RPM) == pytest.approx(150)
    np.testing.assert_allclose(v.engine_torque(np.array([500, 9000]) * RPM), [140, 180])
    np.testing.assert_allclose(v.overall_ratios, np.array([3.00, 2.10, 1.62, 1.30, 1.08, 0.92]) * 4.2)


@pytest.mark.parametrize("path", [EXAMPLE_VEHICLE, SUPERFJ])
def test_save_load_round_trip_is_exact(tmp_path, path):
    v = load_vehicle(path)
    out = save_vehicle(v, tmp_path / "copy.toml")
    assert load_vehicle(out) == v
    # The rpm survive as the numbers written by hand (7500, not 7500.000000000001).
    written = tomllib.loads(out.read_text())["powertrain"]
    original = tomllib.loads(Path(path).read_text())["powertrain"]
    for key in ("engine_speed_rpm", "rev_limit_rpm", "shift_rpm"):
        assert written[key] == original[key]


def test_round_trip_with_effects_and_odd_values(tmp_path):
    v = load_vehicle(EXAMPLE_VEHICLE).with_params(**{
        "name": 'quote " and back\\slash', "mass": 1234.56789, "chassis": None,
        "engine_speed_table": tuple(np.linspace(1000, 7000, 16) * RPM * 1.000123),
        "engine_torque_table": tuple(np.linspace(100, 250, 16)), "rev_limit": 7777.7 * RPM,
        "downforce.cl_a_m2": 0.9, "wind.speed_m_s": 3.0, "wind.direction_deg": -45.0,
    })
    out = save_vehicle(v, tmp_path / "sub" / "v.toml")
    text = out.read_text()
    assert "downforce = { cl_a_m2 = 0.9 }" in text and "[chassis]" not in text
    back = load_vehicle(out)
    # An arbitrary rad/s value need not have an rpm double that converts back to it bit for bit
    # (there are more doubles near 700 than near 7000): equal to the last bit or two.
    speeds = ("engine_speed_table", "rev_limit", "shift_speed")
    for name in speeds:
        np.testing.assert_allclose(getattr(back, name), getattr(v, name), rtol=3e-16, atol=0)
    same = {name: getattr(v, name) for name in speeds}
    assert back.with_params(**same) == v
    assert vehicle_from_dict(vehicle_to_dict(v)).with_params(**same) == v
    assert not list(out.parent.glob(".*tmp"))   # atomic write left no temporary file


def test_with_params_validates_and_keeps_vehicle_frozen():
    v = load_vehicle(EXAMPLE_VEHICLE)
    w = v.with_params(friction_coefficient=1.3, **{"power_loss.torque_scale": 0.9})
    assert w.friction_coefficient == 1.3 and w.effects == {"power_loss": {"torque_scale": 0.9}}
    assert v.friction_coefficient == 1.2 and v.effects == {}
    with pytest.raises(dataclasses.FrozenInstanceError):
        v.mass = 1.0
    with pytest.raises(VehicleError, match="friction_coefficient must be > 0"):
        v.with_params(friction_coefficient=-1.0)
    with pytest.raises(VehicleError, match="unknown vehicle parameter 'cd'"):
        v.with_params(cd=0.3)
    with pytest.raises(VehicleError, match="boost"):
        v.with_params(**{"boost.bar": 1.0})
    with pytest.raises(VehicleError, match="driveline_efficiency"):
        dataclasses.replace(v, driveline_efficiency=1.5)
    assert v.with_params(gravity=9.80665).gravity == 9.80665
    assert w.with_params(effects={}).effects == {}
    assert pickle.loads(pickle.dumps(w)) == w     # batches may be split over processes


def test_exact_message_for_bad_friction(raw):
    raw["tyres"]["friction_coefficient"] = -1.0
    with pytest.raises(VehicleError) as err:
        vehicle_from_dict(raw, source="touring_car.toml")
    assert str(err.value) == "touring_car.toml: [tyres] friction_coefficient must be > 0 (got -1.0)"


def _set(section, key, value):
    def change(d):
        d[section][key] = value
    return change


def _delete(section, key=None):
    def change(d):
        if key is None:
            del d[section]
        else:
            del d[section][key]
    return change


def _add_effect(name, params, chassis=True):
    def change(d):
        d["effects"] = {name: params}
        if not chassis:
            del d["chassis"]
    return change


SPEEDS = [1000, 1500, 2000, 2500, 3000, 3500, 4000, 4500, 5000, 5500, 6000, 6500, 7000, 7500]

BROKEN = {
    "unknown section": (lambda d: d.update(turbo={}), "unknown section [turbo]"),
    "unknown key": (_set("aero", "cd", 0.3), "[aero] unknown key 'cd'"),
    "missing key": (_delete("tyres", "friction_coefficient"), "[tyres] friction_coefficient is missing"),
    "missing section": (_delete("brakes"), "missing section [brakes]"),
    "section not a table": (lambda d: d.update(aero=3), "[aero] must be a table"),
    "string for number": (_set("vehicle", "mass_kg", "heavy"), "[vehicle] mass_kg must be a number"),
    "bool for number": (_set("vehicle", "mass_kg", True), "[vehicle] mass_kg must be a number"),
    "list for number": (_set("vehicle", "mass_kg", [1150]), "[vehicle] mass_kg must be a number"),
    "number for list": (_set("powertrain", "gear_ratios", 3.0), "[powertrain] gear_ratios must be a list"),
    "string in list": (_set("powertrain", "gear_ratios", [3.0, "2"]), "[powertrain] gear_ratios must be a list of numbers (got '2' in the list)"),
    "name not string": (_set("vehicle", "name", 5), "[vehicle] name must be a string"),
    "empty name": (_set("vehicle", "name", " "), "[vehicle] name must be a non-empty"),
    "nan": (_set("aero", "drag_coefficient", math.nan), "[aero] drag_coefficient must be finite"),
    "inf": (_set("aero", "frontal_area_m2", math.inf), "[aero] frontal_area_m2 must be finite"),
    "zero mass": (_set("vehicle", "mass_kg", 0), "[vehicle] mass_kg must be > 0"),
    "negative mass": (_set("vehicle", "mass_kg", -5.0), "[vehicle] mass_kg must be > 0"),
    "zero mu": (_set("tyres", "friction_coefficient", 0.0), "[tyres] friction_coefficient must be > 0"),
    "zero eta": (_set("powertrain", "driveline_efficiency", 0.0), "[powertrain] driveline_efficiency must be in (0, 1]"),
    "eta above 1": (_set("powertrain", "driveline_efficiency", 1.01), "[powertrain] driveline_efficiency must be in (0, 1]"),
    "drive": (_set("vehicle", "drive", "4WD"), "[vehicle] drive must be one of FWD, RWD, AWD"),
    "drive lower case": (_set("vehicle", "drive", "fwd"), "[vehicle] drive must be one of"),
    "no gears": (_set("powertrain", "gear_ratios", []), "[powertrain] gear_ratios must list 1 to 6 gears"),
    "seven gears": (_set("powertrain", "gear_ratios", [4, 3, 2.5, 2, 1.5, 1.2, 1]), "gear_ratios must list 1 to 6"),
    "negative gear": (_set("powertrain", "gear_ratios", [3.0, 2.0, -1.0]), "[powertrain] gear_ratios must all be > 0"),
    "repeated gear": (_set("powertrain", "gear_ratios", [3.0, 2.0, 2.0]), "[powertrain] gear_ratios must decrease"),
    "rising gears": (_set("powertrain", "gear_ratios", [2.0, 3.0]), "[powertrain] gear_ratios must decrease"),
    "zero final drive": (_set("powertrain", "final_drive_ratio", 0), "[powertrain] final_drive_ratio must be > 0"),
    "speeds not increasing": (_set("powertrain", "engine_speed_rpm", SPEEDS[:5] + [2900] + SPEEDS[6:]),
                              "[powertrain] engine_speed_rpm must increase strictly (point 5 is 3000, point 6 is 2900)"),
    "table lengths differ": (_set("powertrain", "engine_torque_nm", [200] * 13),
                             "[powertrain] engine_torque_nm has 13 values but [powertrain] engine_speed_rpm has 14"),
    "one-point table": (lambda d: d["powertrain"].update(engine_speed_rpm=[5000], engine_torque_nm=[200]),
                        "[powertrain] engine_speed_rpm must have 2 to 16 points (got 1)"),
    "17-point table": (lambda d: d["powertrain"].update(engine_speed_rpm=list(range(1000, 8650, 450))[:17],
                                                        engine_torque_nm=[200] * 17),
                       "[powertrain] engine_speed_rpm must have 2 to 16 points (got 17)"),
    "negative torque": (_set("powertrain", "engine_torque_nm", [-5] + [200] * 13),
                        "[powertrain] engine_torque_nm must be >= 0 at full load"),
    "shift below table": (_set("powertrain", "shift_rpm", 900),
                          "[powertrain] shift_rpm must be above the first table speed 1000 (got 900)"),
    "rev limit below table": (lambda d: d["powertrain"].update(rev_limit_rpm=900, shift_rpm=800),
                              "[powertrain] rev_limit_rpm must be above the first table speed 1000"),
    "zero radius": (_set("tyres", "rolling_radius_m", 0.0), "[tyres] rolling_radius_m must be > 0"),
    "zero area": (_set("aero", "frontal_area_m2", 0.0), "[aero] frontal_area_m2 must be > 0"),
    "negative cd": (_set("aero", "drag_coefficient", -0.1), "[aero] drag_coefficient must be >= 0"),
    "zero air density": (_set("aero", "air_density_kg_m3", 0.0), "[aero] air_density_kg_m3 must be > 0"),
    "negative u0": (_set("tyres", "rolling_resistance_u0", -0.01), "[tyres] rolling_resistance_u0 must be >= 0"),
    "negative u1": (_set("tyres", "rolling_resistance_u1_s2_m2", -1e-6), "[tyres] rolling_resistance_u1_s2_m2 must be >= 0"),
    "zero brake": (_set("brakes", "max_force_n", 0), "[brakes] max_force_n must be > 0"),
    "fraction 0": (_set("chassis", "front_weight_fraction", 0.0), "[chassis] front_weight_fraction must be in (0, 1)"),
    "fraction 1": (_set("chassis", "front_weight_fraction", 1.0), "[chassis] front_weight_fraction must be in (0, 1)"),
    "zero cg height": (_set("chassis", "cg_height_m", 0.0), "[chassis] cg_height_m must be > 0"),
    "chassis key missing": (_delete("chassis", "wheelbase_m"), "[chassis] wheelbase_m is missing"),
    "unknown effect": (_add_effect("nitrous", {"shots": 1.0}), "[effects] nitrous is not a known effect"),
    "unknown effect param": (_add_effect("downforce", {"cl_a_m2": 1.0, "cd_a": 1.0}),
                             "[effects] downforce.cd_a is not a parameter of downforce"),
    "missing effect param": (_add_effect("wind", {"speed_m_s": 3.0}), "[effects] wind.direction_deg is missing"),
    "effect param not number": (_add_effect("downforce", {"cl_a_m2": "lots"}), "[effects] downforce.cl_a_m2 must be a number"),
    "effect param bool": (_add_effect("grade", {"elevation_scale": True}), "[effects] grade.elevation_scale must be a number"),
    "effect not a table": (lambda d: d.update(effects={"downforce": 0.9}), "[effects] downforce must be a table"),
    "zero cornering stiffness": (_add_effect("cornering_drag", {"cornering_stiffness_n_per_rad": 0.0}),
                                 "[effects] cornering_drag.cornering_stiffness_n_per_rad must be > 0"),
    "traction limit without chassis": (_add_effect("traction_limit", {"cg_height_m": 0.45}, chassis=False),
                                       "[effects] traction_limit needs a [chassis]"),
}


@pytest.mark.parametrize("case", list(BROKEN))
def test_validation_names_the_key(raw, case):
    change, expected = BROKEN[case]
    change(raw)
    with pytest.raises(VehicleError) as err:
        vehicle_from_dict(raw, source="touring_car.toml")
    message = str(err.value)
    assert message.startswith("touring_car.toml: ") and "\n" not in message
    assert expected in message


@pytest.mark.parametrize("section, key, value", [
    ("powertrain", "rev_limit_rpm", 8000),          # past the table end: torque is held
    ("powertrain", "driveline_efficiency", 1.0),
    ("tyres", "rolling_resistance_u0", 0.0),
    ("tyres", "rolling_resistance_u1_s2_m2", 0),    # TOML integer is a number too
    ("powertrain", "gear_ratios", [1.0]),
    ("powertrain", "shift_rpm", 7500),              # == rev limit
])
def test_edge_values_are_accepted(raw, section, key, value):
    raw[section][key] = value
    v = vehicle_from_dict(raw)
    assert isinstance(v, Vehicle)


def test_sixteen_point_table_and_optional_sections(raw):
    raw["powertrain"]["engine_speed_rpm"] = list(range(1000, 9000, 500))
    raw["powertrain"]["engine_torque_nm"] = [200.0] * 16
    del raw["chassis"]
    v = vehicle_from_dict(raw)
    assert len(v.engine_speed_table) == 16 and v.chassis is None


def test_chassis_and_effect_subtable_syntax(tmp_path):
    text = EXAMPLE_VEHICLE.read_text() + "\n[effects.traction_limit]\ncg_height_m = 0.45\n"
    path = tmp_path / "car.toml"
    path.write_text(text)
    v = load_vehicle(path)
    assert v.chassis == Chassis(0.45, 2.70, 0.60)
    assert v.effects == {"traction_limit": {"cg_height_m": 0.45}}


def test_invalid_toml_names_file_and_line(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text("[vehicle]\nname = \"x\"\nmass_kg = = 3\n")
    with pytest.raises(VehicleError) as err:
        load_vehicle(path)
    assert str(err.value).startswith("broken.toml: not valid TOML") and "line 3" in str(err.value)


def test_missing_file(tmp_path):
    with pytest.raises(VehicleError, match="not found"):
        load_vehicle(tmp_path / "nope.toml")


def test_constructor_rejects_nonsense_types():
    v = load_vehicle(EXAMPLE_VEHICLE)
    with pytest.raises(VehicleError, match="gear_ratios"):
        v.with_params(gear_ratios=3.0)
    with pytest.raises(VehicleError, match="mass must be a number"):
        v.with_params(mass="1150")
    # numpy input is normalised to plain floats and tuples
    w = v.with_params(gear_ratios=np.array(v.gear_ratios), mass=np.float64(1150))
    assert w == v and type(w.mass) is float and isinstance(w.gear_ratios, tuple)
