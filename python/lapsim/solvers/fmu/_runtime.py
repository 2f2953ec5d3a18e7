"""Load the lapsim FMU with fmpy and step it under an external controller.

``CarFmu`` extracts and reads an FMU once; ``CarFmu.session()`` instantiates it and
gives a ``Session`` that a driver steps: set the inputs, advance to the next control
time with CVODE (fmpy's SUNDIALS binding), read the outputs. An input change is handled
as an event (event mode, discrete update, solver reset), so the states stay continuous
across control steps and the integrator never steps over a gear change.

FMI 3.0 and FMI 2.0 Model Exchange are both accepted (fmu/ holds FMI 3.0, fmu/fmi2/ FMI
2.0; an OpenModelica build is FMI 2.0 too).
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from ctypes import POINTER, byref, c_double, c_uint32
from pathlib import Path
from typing import Mapping

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Model, defaultCallbacks, fmi2Boolean, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
from fmpy.fmi3 import FMU3Model, fmi3Boolean
from fmpy.sundials import CVodeSolver

from lapsim.build import LIBRARY_NAME, MODELICA_DIR, default_fmu_path, fmu_source_hash, source_hash
from lapsim.errors import FmuError

N_GEARS = 6
N_TABLE = 16
INPUTS = ("throttle", "brake_force", "gear")
OUTPUTS = ("v", "s", "a_x", "engine_speed", "engine_torque", "traction_force", "drag_force", "rolling_force")


def check_fmu_current(path: str | os.PathLike, library: Path = MODELICA_DIR / LIBRARY_NAME) -> None:
    """Raise FmuError when the FMU was built from other Modelica sources than ``library``."""
    recorded = fmu_source_hash(path)
    if recorded is None or not Path(library).is_dir():
        return  # a foreign FMU, or no sources to compare against
    if recorded != source_hash(library):
        raise FmuError(f"{path} is stale: the Modelica sources changed since it was built; run 'lapsim build-fmu'")


def fmu_parameters(vehicle) -> dict[str, float]:
    """Start values that put ``vehicle`` (a lapsim.model._vehicle.Vehicle) into the FMU."""
    gears = list(vehicle.gear_ratios)
    if not 1 <= len(gears) <= N_GEARS:
        raise FmuError(f"the FMU takes 1..{N_GEARS} gears, vehicle has {len(gears)}")
    speeds = list(vehicle.engine_speed_table)
    torques = list(vehicle.engine_torque_table)
    if len(speeds) > N_TABLE:
        raise FmuError(f"the FMU takes at most {N_TABLE} torque-table points, vehicle has {len(speeds)}")
    # Pad the table past its end with the last torque: identical to clamping.
    while len(speeds) < N_TABLE:
        speeds.append(speeds[-1] + 1.0)
        torques.append(torques[-1])
    gears += [gears[-1]] * (N_GEARS - len(gears))
    values = {
        "mass": vehicle.mass,
        "drag_coefficient": vehicle.drag_coefficient,
        "frontal_area": vehicle.frontal_area,
        "air_density": vehicle.air_density,
        "driveline_efficiency": vehicle.driveline_efficiency,
        "rolling_resistance_u0": vehicle.rolling_resistance_u0,
        "rolling_resistance_u1": vehicle.rolling_resistance_u1,
        "wheel_radius": vehicle.wheel_radius,
        "final_drive_ratio": vehicle.final_drive_ratio,
        "rev_limit": vehicle.rev_limit,
        "gravity": vehicle.gravity,
    }
    values.update({f"gear_ratio[{i + 1}]": g for i, g in enumerate(gears)})
    values.update({f"engine_speed_table[{i + 1}]": w for i, w in enumerate(speeds)})
    values.update({f"engine_torque_table[{i + 1}]": t for i, t in enumerate(torques)})
    return {k: float(v) for k, v in values.items()}


class _NoInput:
    """fmpy's CVodeSolver wants an input object; the driver sets inputs itself."""

    def apply(self, time, continuous=True, discrete=True, after_event=False):
        return None


class CarFmu:
    """An extracted lapsim FMU, ready to be instantiated many times."""

    def __init__(self, path: str | os.PathLike | None = None, check_current: bool = True):
        self.path = Path(path) if path is not None else default_fmu_path()
        if not self.path.is_file():
            raise FmuError(f"FMU not found: {self.path}; build it with 'lapsim build-fmu'")
        if check_current:
            check_fmu_current(self.path)
        try:
            self.description = read_model_description(str(self.path), validate=False)
        except Exception as error:  # fmpy raises plain Exceptions for broken archives
            raise FmuError(f"{self.path}: not a readable FMU ({str(error).splitlines()[0]})") from None
        if self.description.modelExchange is None:
            raise FmuError(f"{self.path}: the FMU has no Model Exchange interface")
        self.fmi3 = self.description.fmiVersion.startswith("3")
        self.references = {v.name: v.valueReference for v in self.description.modelVariables}
        missing = [n for n in INPUTS + OUTPUTS if n not in self.references]
        if missing:
            raise FmuError(f"{self.path}: not a lapsim car FMU, missing variables {', '.join(missing)}")
        self.parameter_names = [v.name for v in self.description.modelVariables if v.causality == "parameter"]
        self.input_names = [v.name for v in self.description.modelVariables if v.causality == "input"]
        self.output_names = [v.name for v in self.description.modelVariables if v.causality == "output"]
        self._unzipped = extract(str(self.path), unzipdir=tempfile.mkdtemp(prefix="lapsim-fmu-"))

    def __del__(self):
        unzipped = getattr(self, "_unzipped", None)
        if unzipped:
            shutil.rmtree(unzipped, ignore_errors=True)

    def session(self, parameters: Mapping[str, float] | None = None, *, v0: float = 0.0, s0: float = 0.0,
                relative_tolerance: float = 1e-6, max_step: float = 0.5, integrator: str = "cvode") -> "Session":
        """An initialised instance; ``integrator`` is ``"cvode"`` (adaptive BDF with event
        location) or ``"midpoint"`` (explicit midpoint rule, second order, steps of at most
        ``max_step``: for a controller whose inputs hold over a short control step, where the
        zero-order hold errs more than the integration; it evaluates the model twice a step
        where CVODE, restarted at every input change, needs several times more)."""
        if integrator not in ("cvode", "midpoint"):
            raise FmuError(f"integrator must be 'cvode' or 'midpoint' (got {integrator!r})")
        return Session(self, dict(parameters or {}), v0, s0, relative_tolerance, max_step, integrator)


class Session:
    """One instantiated, initialised FMU in continuous-time mode under an external controller."""

    def __init__(self, car: CarFmu, parameters: dict, v0: float, s0: float, rtol: float, max_step: float,
                 integrator: str = "cvode"):
        unknown = sorted(set(parameters) - set(car.parameter_names))
        if unknown:
            raise FmuError(f"{car.path}: unknown FMU parameter(s) {', '.join(unknown)}")
        bad = [k for k, v in parameters.items() if not np.isfinite(v)]
        if bad:
            raise FmuError(f"FMU parameter(s) {', '.join(bad)} must be finite numbers")
        self.car = car
        md = car.description
        kwargs = dict(guid=md.guid, unzipDirectory=car._unzipped,
                      modelIdentifier=md.modelExchange.modelIdentifier, instanceName="lapsim")
        self.fmu = FMU3Model(**kwargs) if car.fmi3 else FMU2Model(**kwargs)
        self._messages: list[str] = []
        self._instantiate()
        self.time = 0.0
        refs = car.references
        self.input_names = list(INPUTS) + [n for n in car.input_names if n not in INPUTS]
        self.output_names = list(OUTPUTS) + [n for n in car.output_names if n not in OUTPUTS]
        self._input_refs = [refs[n] for n in self.input_names]
        self._output_refs = [refs[n] for n in self.output_names]
        self.inputs = [0.0] * len(self.input_names)
        self.inputs[2] = 1.0  # first gear
        if car.fmi3:
            self.fmu.enterInitializationMode(startTime=0.0)
        else:
            self.fmu.setupExperiment(startTime=0.0)
            self.fmu.enterInitializationMode()
        values = dict(parameters, v=float(v0), s=float(s0))
        self.fmu.setReal([refs[k] for k in values], list(values.values())) if not car.fmi3 else \
            self.fmu.setFloat64([refs[k] for k in values], list(values.values()))
        self._set_inputs(self.inputs)
        try:
            self.fmu.exitInitializationMode()
        except Exception:  # fmpy raises a plain Exception on an error status
            self.fmu.freeInstance()
            detail = self._messages[-1] if self._messages else "no message from the FMU"
            raise FmuError(f"{car.path}: the FMU refused the parameters: {detail}") from None
        self._update_discrete_states()
        self.fmu.enterContinuousTimeMode()
        nx = md.numberOfContinuousStates
        nz = md.numberOfEventIndicators
        self.max_step = max_step
        self.fixed = integrator == "midpoint"
        if self.fixed:
            self._init_fixed_step(nx)
            return
        self.solver = CVodeSolver(
            nx=nx, nz=nz,
            get_x=self.fmu.getContinuousStates, set_x=self.fmu.setContinuousStates,
            get_dx=self.fmu.getContinuousStateDerivatives if car.fmi3 else self.fmu.getDerivatives,
            get_z=self.fmu.getEventIndicators,
            get_nominals=self.fmu.getNominalsOfContinuousStates,
            set_time=self.fmu.setTime, startTime=0.0, maxStep=max_step,
            relativeTolerance=rtol, input=_NoInput(),
        )

    def _instantiate(self) -> None:
        """Instantiate with a logger that keeps the FMU's messages, so that an error can say
        which Modelica assert failed. The ctypes callbacks live as long as the session."""

        def keep(message: bytes) -> None:
            self._messages.append(message.decode("utf-8", "replace"))

        if self.car.fmi3:
            self.fmu.instantiate(logMessage=lambda env, status, category, message: keep(message))
            return
        self._callbacks = fmi2CallbackFunctions()
        # FMI 2 messages are printf formats; lapsim's FMUs double a literal '%'
        self._callbacks.logger = fmi2CallbackLoggerTYPE(
            lambda env, name, status, category, message: keep(message.replace(b"%%", b"%")))
        self._callbacks.allocateMemory = defaultCallbacks.allocateMemory
        self._callbacks.freeMemory = defaultCallbacks.freeMemory
        self.fmu.instantiate(callbacks=self._callbacks)

    def _init_fixed_step(self, nx: int) -> None:
        """Raw FMI entry points for the fixed-step loop (fmpy's wrappers cost more than the model)."""
        functions = self.fmu._functions
        prefix = "fmi3" if self.car.fmi3 else "fmi2"
        self._c = self.fmu.component
        self._f_time = functions[prefix + "SetTime"]
        self._f_set_x = functions[prefix + "SetContinuousStates"]
        self._f_get_x = functions[prefix + "GetContinuousStates"]
        self._f_dx = functions["fmi3GetContinuousStateDerivatives" if self.car.fmi3 else "fmi2GetDerivatives"]
        self._f_done = functions[prefix + "CompletedIntegratorStep"]
        self._nx = nx
        self._x = np.zeros(nx)
        self._xs = np.zeros(nx)
        self._dx = np.zeros(nx)
        self._px = self._x.ctypes.data_as(POINTER(c_double))
        self._pxs = self._xs.ctypes.data_as(POINTER(c_double))
        self._pdx = self._dx.ctypes.data_as(POINTER(c_double))
        kind = fmi3Boolean if self.car.fmi3 else fmi2Boolean
        self._enter_event, self._terminate = kind(), kind()
        self._flag_refs = (byref(self._enter_event), byref(self._terminate))
        getter = functions["fmi3GetFloat64" if self.car.fmi3 else "fmi2GetReal"]
        n_out = len(self._output_refs)
        self._out_vr = (c_uint32 * n_out)(*self._output_refs)
        self._out_values = (c_double * n_out)()
        if self.car.fmi3:
            self._get_outputs = lambda: getter(self._c, self._out_vr, n_out, self._out_values, n_out)
        else:
            self._get_outputs = lambda: getter(self._c, self._out_vr, n_out, self._out_values)

    def _check(self, status: int, what: str) -> None:
        if status > 1:  # fmi2/3 Discard, Error or Fatal
            raise FmuError(f"the FMU failed to {what} (status {status})")

    def _midpoint_step(self, h: float) -> None:
        """One explicit midpoint (second-order Runge-Kutta) step of h with the inputs held.

        The first stage is taken at the time and states the FMU already holds, so when the
        outputs were just read and the inputs did not change the FMU answers from its cache.
        """
        c, nx = self._c, self._nx
        self._check(self._f_get_x(c, self._px, nx), "give its states")
        self._check(self._f_dx(c, self._pdx, nx), "evaluate its derivatives")
        t0, x0, xs = self.time, self._x, self._xs
        np.multiply(self._dx, 0.5 * h, out=xs)
        xs += x0
        self._check(self._f_time(c, t0 + 0.5 * h), "set the time")
        self._check(self._f_set_x(c, self._pxs, nx), "take its states")
        self._check(self._f_dx(c, self._pdx, nx), "evaluate its derivatives")
        np.multiply(self._dx, h, out=xs)
        xs += x0
        self.time = t0 + h
        self._check(self._f_time(c, self.time), "set the time")
        self._check(self._f_set_x(c, self._pxs, nx), "take its states")
        self._check(self._f_done(c, True, *self._flag_refs), "complete an integrator step")
        if self._terminate.value:
            raise FmuError("the FMU requested termination")
        if self._enter_event.value:
            self._event()

    def _set_inputs(self, values) -> None:
        setter = self.fmu.setFloat64 if self.car.fmi3 else self.fmu.setReal
        setter(self._input_refs, [float(v) for v in values])

    def _update_discrete_states(self) -> None:
        update = self.fmu.updateDiscreteStates if self.car.fmi3 else self.fmu.newDiscreteStates
        while True:
            result = update()
            needs_update, terminate = result[0], result[1]
            if terminate:
                raise FmuError("the FMU requested termination")
            if not needs_update:
                break

    def _event(self, new_inputs=None) -> None:
        self.fmu.enterEventMode()
        if new_inputs is not None:
            self._set_inputs(new_inputs)
        self._update_discrete_states()
        self.fmu.enterContinuousTimeMode()
        if not self.fixed:
            self.solver.reset(self.time)

    def set_inputs(self, throttle: float, brake_force: float, gear: float, **extra: float) -> None:
        """Apply the controller's inputs; ``extra`` sets the variant's further inputs by name
        (curvature, road_grade, heading of the ExtendedCar). Unchanged inputs cost nothing."""
        new = list(self.inputs)
        new[0], new[1], new[2] = float(throttle), float(brake_force), float(gear)
        for name, value in extra.items():
            try:
                new[self.input_names.index(name)] = float(value)
            except ValueError:
                raise FmuError(f"{self.car.path}: the FMU has no input {name!r}") from None
        if not all(map(math.isfinite, new)):
            raise FmuError(f"non-finite FMU input {dict(zip(self.input_names, new))}")
        if new == self.inputs:
            return
        if self.fixed and new[2] == self.inputs[2]:
            # continuous inputs may be set in continuous-time mode; a fixed-step integrator has
            # no history to reset (the gear, a discrete choice, still goes through an event)
            self.inputs = new
            self._set_inputs(new)
            return
        self.inputs = new
        self._event(new)

    def advance(self, t_next: float) -> None:
        """Integrate to ``t_next``, stopping and restarting at every state event (cvode)."""
        if self.fixed:
            while self.time < t_next - 1e-12:
                self._midpoint_step(min(self.max_step, t_next - self.time))
            return
        while self.time < t_next - 1e-12:
            state_event, _, reached = self.solver.step(self.time, t_next)
            self.time = reached
            self.fmu.setTime(reached)
            step_event = False
            if self.car.fmi3:
                step_event, terminate = self.fmu.completedIntegratorStep()
            else:
                step_event, terminate = self.fmu.completedIntegratorStep()
            if terminate:
                raise FmuError("the FMU requested termination")
            if state_event or step_event:
                self._event()

    def outputs(self) -> dict[str, float]:
        if self.fixed:
            if self._get_outputs() > 1:
                raise FmuError("the FMU failed to give its outputs")
            return dict(zip(self.output_names, self._out_values))
        getter = self.fmu.getFloat64 if self.car.fmi3 else self.fmu.getReal
        return dict(zip(self.output_names, getter(self._output_refs)))

    def close(self) -> None:
        try:
            self.fmu.terminate()
        finally:
            self.fmu.freeInstance()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
