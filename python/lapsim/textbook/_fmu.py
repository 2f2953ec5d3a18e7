"""The textbook examples' FMUs through fmpy: simulate, and linearise by central differences.

FMI 3.0 Model Exchange (the casadi build) and FMI 2.0 Model Exchange (an OpenModelica build).
"""

from __future__ import annotations

import ctypes
import shutil
import tempfile
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi2 import FMU2Model
from fmpy.fmi3 import FMU3Model

from ..build import default_fmu_path
from ..errors import FmuError
from ..solvers.fmu import check_fmu_current


class ExampleFmu:
    """One example FMU of the library, extracted once and checked against the Modelica sources."""

    def __init__(self, model_name: str, path: str | Path | None = None):
        self.model_name = model_name
        self.path = Path(path) if path is not None else default_fmu_path(model_name)
        if not self.path.is_file():
            raise FmuError(f"FMU not found: {self.path}; build it with 'lapsim build-fmu --all'")
        check_fmu_current(self.path)
        self.description = read_model_description(str(self.path), validate=False)
        if self.description.modelExchange is None:
            raise FmuError(f"{self.path}: the FMU has no Model Exchange interface")
        self.fmi3 = self.description.fmiVersion.startswith("3")
        self.references = {v.name: v.valueReference for v in self.description.modelVariables}
        self.state_names = [d.variable.derivative.name for d in self.description.derivatives]
        self._unzipped = extract(str(self.path), unzipdir=tempfile.mkdtemp(prefix="lapsim-textbook-"))

    def __del__(self):
        unzipped = getattr(self, "_unzipped", None)
        if unzipped:
            shutil.rmtree(unzipped, ignore_errors=True)

    def _check_names(self, names) -> None:
        unknown = sorted(set(names) - set(self.references))
        if unknown:
            raise FmuError(f"{self.path}: no variable(s) {', '.join(unknown)}")

    def simulate(self, start_values: Mapping[str, float] | None = None, *, stop_time: float | None = None,
                 output_interval: float | None = None, relative_tolerance: float = 1e-8,
                 outputs: Sequence[str] | None = None) -> np.ndarray:
        """Simulate with fmpy (CVODE); returns fmpy's structured array (``time`` and the outputs)."""
        start_values = dict(start_values or {})
        self._check_names(list(start_values) + list(outputs or []))
        return simulate_fmu(
            self._unzipped, model_description=self.description, validate=False,
            start_values=start_values, stop_time=stop_time, output_interval=output_interval,
            relative_tolerance=relative_tolerance, output=list(outputs) if outputs else None,
        )

    def linearize(self, parameters: Mapping[str, float] | None = None, *, step: float = 1e-3) -> np.ndarray:
        """Jacobian d(dx/dt)/dx at the start values, by central differences.

        The textbook models are linear, so a central difference is exact up to rounding for
        any step. Rows and columns follow :attr:`state_names`.
        """
        parameters = dict(parameters or {})
        self._check_names(parameters)
        md = self.description
        kwargs = dict(guid=md.guid, unzipDirectory=self._unzipped,
                      modelIdentifier=md.modelExchange.modelIdentifier, instanceName="lapsim-textbook")
        fmu = FMU3Model(**kwargs) if self.fmi3 else FMU2Model(**kwargs)
        fmu.instantiate()
        try:
            if self.fmi3:
                fmu.enterInitializationMode(startTime=0.0)
            else:
                fmu.setupExperiment(startTime=0.0)
                fmu.enterInitializationMode()
            if parameters:
                setter = fmu.setFloat64 if self.fmi3 else fmu.setReal
                setter([self.references[k] for k in parameters], [float(v) for v in parameters.values()])
            fmu.exitInitializationMode()
            update = fmu.updateDiscreteStates if self.fmi3 else fmu.newDiscreteStates
            while True:
                needs_update, terminate = update()[:2]
                if terminate:
                    raise FmuError(f"{self.path}: the FMU requested termination")
                if not needs_update:
                    break
            fmu.enterContinuousTimeMode()
            n = md.numberOfContinuousStates
            x0 = np.zeros(n)
            dx = np.zeros(n)
            pointer = ctypes.POINTER(ctypes.c_double)
            derivatives = fmu.getContinuousStateDerivatives if self.fmi3 else fmu.getDerivatives
            fmu.getContinuousStates(x0.ctypes.data_as(pointer), n)

            def rates(x):
                x = np.ascontiguousarray(x, dtype=float)
                fmu.setContinuousStates(x.ctypes.data_as(pointer), n)
                derivatives(dx.ctypes.data_as(pointer), n)
                return dx.copy()

            jacobian = np.empty((n, n))
            for j in range(n):
                e = np.zeros(n)
                e[j] = step
                jacobian[:, j] = (rates(x0 + e) - rates(x0 - e)) / (2.0 * step)
            fmu.terminate()
        finally:
            fmu.freeInstance()
        return jacobian
