"""Where the Modelica sources and the built FMUs live, and the hash that ties them together.

This module needs neither pymoca nor casadi: the runtime (:mod:`lapsim.solvers.fmu`) uses it to
find an FMU and to refuse a stale one, and it must work where only the FMUs are installed.
"""

from __future__ import annotations

import hashlib
import os
import zipfile
from pathlib import Path

from lapsim.errors import BuildError

LIBRARY_NAME = "LapSim"
MODELICA_DIR = Path(__file__).resolve().parents[3] / "modelica"
FMU_DIR = Path(__file__).resolve().parents[3] / "fmu"
DEFAULT_MODEL = "LapSim.Vehicles.PointMassCar"
EXTENDED_MODEL = "LapSim.Vehicles.ExtendedCar"
# The build's table of models: ``build-fmu --all`` compiles each row to fmu/<identifier>.fmu
# (FMI 3.0) and fmu/fmi2/<identifier>.fmu (FMI 2.0).
VARIANTS = (
    DEFAULT_MODEL,
    EXTENDED_MODEL,
    "LapSim.Longitudinal.Examples.Braking",
    "LapSim.Longitudinal.Examples.Launch",
    "LapSim.Lateral.Examples.SteadyTurning",
    "LapSim.Lateral.Examples.SineSteer",
    "LapSim.Vertical.Examples.HarmonicRoad",
    "LapSim.Engine.Examples.ThrottleStep",
)
# Every model is built for each of these FMI versions, with Model Exchange and Co-Simulation.
FMI_VERSIONS = ("3.0", "2.0")
_FMI_SUBDIRECTORY = {"3.0": "", "2.0": "fmi2"}
# Archive member holding the SHA-256 of the Modelica sources an FMU was built from.
HASH_MEMBER = "extra/org.lapsim.build/sources.sha256"


def source_files(library: Path) -> list[Path]:
    """All ``.mo`` files of the library, sorted so hashes and builds are reproducible."""
    return sorted(p for p in Path(library).rglob("*.mo") if p.is_file())


def source_hash(library: Path) -> str:
    """SHA-256 over the relative paths and contents of every Modelica source file."""
    library = Path(library)
    digest = hashlib.sha256()
    for path in source_files(library):
        digest.update(path.relative_to(library).as_posix().encode())
        digest.update(b"\0")
        digest.update(path.read_bytes().replace(b"\r\n", b"\n"))
        digest.update(b"\0")
    return digest.hexdigest()


def fmu_identifier(model_name: str) -> str:
    """The FMU's model identifier (and file stem) for a Modelica class name."""
    return model_name.replace("LapSim.Vehicles.", "LapSim_").replace(".", "_")


def default_fmu_path(model_name: str = DEFAULT_MODEL, fmi_version: str = "3.0") -> Path:
    """Where ``lapsim build-fmu`` puts the FMU of ``model_name``: fmu/ for FMI 3.0,
    fmu/fmi2/ for FMI 2.0."""
    if fmi_version not in _FMI_SUBDIRECTORY:
        raise BuildError(f"unknown FMI version {fmi_version!r}: use {' or '.join(FMI_VERSIONS)}")
    return FMU_DIR / _FMI_SUBDIRECTORY[fmi_version] / f"{fmu_identifier(model_name)}.fmu"


def fmu_source_hash(fmu_path: str | os.PathLike) -> str | None:
    """The Modelica source hash recorded in an FMU, or None for a foreign FMU."""
    try:
        with zipfile.ZipFile(fmu_path) as archive:
            return archive.read(HASH_MEMBER).decode().strip()
    except KeyError:
        return None
    except (OSError, zipfile.BadZipFile) as error:
        raise BuildError(f"{fmu_path}: not a readable FMU ({error})") from None
