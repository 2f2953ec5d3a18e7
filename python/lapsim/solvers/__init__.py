"""The two lap solvers: the quasi-steady-state solver (:mod:`lapsim.solvers.qss`) and the
FMU driven by a driver controller (:mod:`lapsim.solvers.fmu`). Both give a LapResult.
"""

__all__ = ["fmu", "qss"]
