"""The FMI 2.0 co-simulation FMU in libcosim (libcosimpy, from PyPI), a host lapsim does not
control: a 20 s wide-open-throttle run with upshifts against fmpy's run of the same FMU."""

import fmpy
import numpy as np
from libcosimpy.CosimEnums import CosimExecutionState  # noqa: F401  (import proves the wheel loads)
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
from libcosimpy.CosimManipulator import CosimManipulator
from libcosimpy.CosimObserver import CosimObserver
from libcosimpy.CosimSlave import CosimLocalSlave

from lapsim.build import default_fmu_path
from test_fmu_physics import PARAMS, wot_schedule

FMU = str(default_fmu_path(fmi_version="2.0"))
STEP = 0.01  # s
T_END = 20.0
NANOSECONDS = 1_000_000_000


def _gear_changes():
    """(step index, gear) of the upshifts of the reference WOT run, on the 10 ms grid."""
    schedule = wot_schedule(t_lift=T_END, t_brake=T_END + 1.0, t_end=T_END, brake_force=0.0)
    return [(int(np.ceil(round(t / STEP, 9))), gear) for t, throttle, _, gear in schedule if throttle == 1.0]


def test_libcosim_runs_the_fmi2_fmu_like_fmpy():
    log_output_level(CosimLogLevel.WARNING)
    changes = _gear_changes()
    assert len(changes) >= 3  # it really shifts within 20 s
    execution = CosimExecution.from_step_size(step_size=int(STEP * NANOSECONDS))
    car = execution.add_local_slave(local_slave=CosimLocalSlave(fmu_path=FMU, instance_name="car"))
    refs = {v.name.decode(): v.reference for v in execution.slave_variables(car)}
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer=observer)
    override = CosimManipulator.create_override()
    execution.add_manipulator(manipulator=override)
    for name, value in PARAMS.items():
        execution.real_initial_value(car, refs[name], value)
    execution.real_initial_value(car, refs["throttle"], 1.0)
    execution.real_initial_value(car, refs["gear"], 1.0)
    shifts = dict(changes)
    n_steps = round(T_END / STEP)
    for k in range(n_steps):
        if k in shifts and k > 0:
            override.slave_real_values(car, [refs["gear"]], [float(shifts[k])])
        assert execution.step()
    v_libcosim = observer.last_real_values(car, [refs["v"]])[0]
    assert execution.status().current_time == n_steps * int(STEP * NANOSECONDS)

    rows = [(k * STEP, 1.0, 0.0, float(g)) for k, g in changes]
    rows = sum(([r, (changes[i + 1][0] * STEP if i + 1 < len(changes) else T_END, *r[1:])] for i, r in enumerate(rows)), [])
    inputs = np.array(rows, dtype=[("time", float), ("throttle", float), ("brake_force", float), ("gear", float)])
    result = fmpy.simulate_fmu(FMU, fmi_type="CoSimulation", stop_time=T_END, start_values=PARAMS, input=inputs,
                               output_interval=STEP, output=["v"])
    assert result["v"][-1] > 30.0
    assert abs(v_libcosim - result["v"][-1]) <= 0.05
