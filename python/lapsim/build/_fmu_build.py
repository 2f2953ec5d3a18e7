"""Build an FMU from the Modelica library: ``lapsim build-fmu``.

With OpenModelica's ``omc`` on PATH the build uses it (``buildModelFMU``, FMI 2.0, ME and
CS). Otherwise: pymoca flattens (``lapsim.build._modelica``), ``lapsim.build._causalize`` solves for
der(x), and casadi's ``DaeBuilder`` generates and compiles an FMI 3.0 Model Exchange FMU.

Either way the FMU carries the SHA-256 of the Modelica sources in
``extra/org.lapsim.build/sources.sha256`` (and in the model description's ``version``), so a
stale FMU can be detected, and the archive is written with fixed timestamps through a
temporary file, so a failed build never leaves half an FMU behind.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import shutil
import subprocess
import tempfile
import time
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

from lapsim import __version__
from lapsim._io import atomic_write_bytes
from lapsim.errors import BuildError
from lapsim.build._modelica import flatten
from lapsim.build._sources import (  # noqa: F401 (re-exported)
    DEFAULT_MODEL,
    EXTENDED_MODEL,
    HASH_MEMBER,
    LIBRARY_NAME,
    MODELICA_DIR,
    VARIANTS,
    default_fmu_path,
    fmu_identifier,
    fmu_source_hash,
    source_hash,
)
_ZIP_DATE = (2020, 1, 1, 0, 0, 0)

# SI base-unit exponents of every unit the library uses, for the FMI UnitDefinitions.
_BASE_UNITS = {
    "1": {},
    "s": {"s": 1},
    "m": {"m": 1},
    "m2": {"m": 2},
    "kg": {"kg": 1},
    "m/s": {"m": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2},
    "N": {"kg": 1, "m": 1, "s": -2},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
    "kg/m3": {"kg": 1, "m": -3},
    "s2/m2": {"s": 2, "m": -2},
    "kg.m2": {"kg": 1, "m": 2},
    "N/rad": {"kg": 1, "m": 1, "s": -2, "rad": -1},
    "rad/N": {"kg": -1, "m": -1, "s": 2, "rad": 1},
    "1/m": {"m": -1},
    "deg": {"rad": 1},
    "Hz": {"s": -1},
    "1/s": {"s": -1},
    "kg/s": {"kg": 1, "s": -1},
    "N/m": {"kg": 1, "s": -2},
    "N.s/m": {"kg": 1, "s": -1},
    "N.s/rad": {"kg": 1, "m": 1, "s": -1, "rad": -1},
    "N.m/rad": {"kg": 1, "m": 2, "s": -2, "rad": -1},
    "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1},
    "Pa": {"kg": 1, "m": -1, "s": -2},
    "Pa/kg": {"m": -1, "s": -2},
    "kg/rad": {"kg": 1, "rad": -1},
    "kg/(s.rad)": {"kg": 1, "s": -1, "rad": -1},
    "N.m/Pa": {"m": 3},
    "N.m/kg": {"m": 2, "s": -2},
    "1/(kg.m2)": {"kg": -1, "m": -2},
}

# Physical ranges of the inputs, written into the model description for other tools.
_INPUT_RANGES = {"throttle": (0.0, 1.0), "brake_force": (0.0, None), "gear": (0.0, 6.0)}


def build_fmu(
    model_name: str = DEFAULT_MODEL,
    output: str | os.PathLike | None = None,
    library: str | os.PathLike = MODELICA_DIR / LIBRARY_NAME,
    backend: str = "auto",
) -> Path:
    """Compile ``model_name`` to an FMU at ``output`` and return its path."""
    library = Path(library)
    output = Path(output) if output is not None else default_fmu_path(model_name)
    if backend not in ("auto", "omc", "casadi"):
        raise BuildError(f"unknown build backend {backend!r}: use auto, omc or casadi")
    if backend == "omc" or (backend == "auto" and shutil.which("omc")):
        if not shutil.which("omc"):
            raise BuildError("backend 'omc' requested but omc is not on PATH")
        members = _build_with_omc(model_name, library)
    else:
        members = _build_with_casadi(model_name, library)
    members[HASH_MEMBER] = (source_hash(library) + "\n").encode()
    return atomic_write_bytes(output, _zip(members))


def _zip(members: dict[str, bytes]) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        for name in sorted(members):
            info = zipfile.ZipInfo(name, date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            archive.writestr(info, members[name])
    return buffer.getvalue()


def _build_with_omc(model_name: str, library: Path) -> dict[str, bytes]:
    identifier = fmu_identifier(model_name)
    with tempfile.TemporaryDirectory(prefix="lapsim-omc-") as work:
        script = Path(work) / "build.mos"
        script.write_text(
            f'loadFile("{(library / "package.mo").as_posix()}"); getErrorString();\n'
            f'buildModelFMU({model_name}, version="2.0", fmuType="me_cs", fileNamePrefix="{identifier}"); '
            "getErrorString();\n"
        )
        result = subprocess.run(["omc", script.name], cwd=work, capture_output=True, text=True)
        fmu = Path(work) / f"{identifier}.fmu"
        if result.returncode != 0 or not fmu.is_file():
            detail = (result.stdout + result.stderr).strip().splitlines()
            raise BuildError(f"omc failed to build {model_name}: {detail[-1] if detail else 'no output'}")
        with zipfile.ZipFile(fmu) as archive:
            return {name: archive.read(name) for name in archive.namelist() if not name.endswith("/")}


def _build_with_casadi(model_name: str, library: Path) -> dict[str, bytes]:
    import casadi as ca
    import fmpy

    from lapsim.build._causalize import causalize

    model = causalize(flatten(model_name, library))
    identifier = fmu_identifier(model_name)
    dae = ca.DaeBuilder(identifier)

    def options(variable, **extra):
        opts = {k: v for k, v in extra.items() if v is not None}
        if variable.unit:
            opts["unit"] = variable.unit
        if variable.description:
            opts["description"] = variable.description
        return opts

    _expand_to_scalar_graph(model)
    for p in model.parameters:
        dae.add(p.name, "parameter", "tunable", p.symbol, options(p, start=p.start))
    for u in model.inputs:
        low, high = _INPUT_RANGES.get(u.name, (None, None))
        dae.add(u.name, "input", "continuous", u.symbol, options(u, start=u.start, min=low, max=high))
    for x in model.states:
        dae.add(x.name, "output", "continuous", x.symbol, options(x, start=x.start, initial="exact"))
    for name, expression in model.outputs.items():
        variable = model.output_variables[name]
        symbol = ca.MX.sym(name)
        dae.add(name, "output", "continuous", symbol, options(variable))
        dae.eq(symbol, expression)
    for x, derivative in zip(model.states, model.state_derivatives):
        dae.eq(dae.der(x.symbol), derivative)
    for indicator in model.event_indicators:
        dae.when(indicator < 0, [])

    include = Path(fmpy.__file__).parent / "c-code"
    with tempfile.TemporaryDirectory(prefix="lapsim-fmu-") as work, contextlib.chdir(work):
        try:
            files = dae.export_fmu({"no_warning": True})
            files = dae.compile_fmu(files, {"include_dirs": [str(include)]})
        except RuntimeError as error:
            lines = [l for l in str(error).splitlines() if l.strip()]
            raise BuildError(f"casadi could not compile {model_name}: {lines[-1] if lines else error}") from None
        members = {archive: Path(local).read_bytes() for local, archive in files.items()}
    members = {name.removeprefix("./"): data for name, data in members.items()}
    members["modelDescription.xml"] = _finish_model_description(
        members["modelDescription.xml"], model_name, source_hash(library), model.experiment
    )
    return members


def _expand_to_scalar_graph(model) -> None:
    """Rewrite the model's expressions as one call of an SX (scalar) function.

    pymoca unrolls a Modelica ``for`` loop into nested ``map`` calls that each evaluate
    every iteration; expanding to SX keeps only the operations an output needs, which
    makes the generated C code several times faster.
    """
    import casadi as ca

    symbols = [v.symbol for v in model.states + model.inputs + model.parameters]
    names = list(model.outputs)
    expressions = list(model.state_derivatives) + [model.outputs[n] for n in names] + list(model.event_indicators)
    expanded = ca.Function("lapsim_model", symbols, expressions).expand()
    results = expanded.call(symbols)
    n_x, n_y = len(model.state_derivatives), len(names)
    model.state_derivatives = results[:n_x]
    model.outputs = dict(zip(names, results[n_x : n_x + n_y]))
    model.event_indicators = results[n_x + n_y :]


def _finish_model_description(xml: bytes, model_name: str, sources_sha256: str, experiment) -> bytes:
    """Make casadi's model description pass fmpy's validation and carry the build facts."""
    import casadi as ca
    import pymoca

    root = ET.fromstring(xml)
    # casadi's helper variables (__assign__der(v)__) are legal only with flat naming.
    root.set("variableNamingConvention", "flat")
    root.set("generationTool", f"lapsim {__version__} (pymoca {pymoca.__version__}, CasADi {ca.__version__})")
    root.set("description", f"{model_name} from the lapsim Modelica library")
    root.set("version", f"modelica-sha256:{sources_sha256}")

    variables = root.find("ModelVariables")
    units = sorted({v.get("unit") for v in variables if v.get("unit")})
    unknown = [u for u in units if u not in _BASE_UNITS]
    if unknown:
        raise BuildError(f"{model_name}: no SI definition for unit(s) {', '.join(unknown)}")
    definitions = ET.Element("UnitDefinitions")
    for unit in units:
        element = ET.SubElement(definitions, "Unit", name=unit)
        ET.SubElement(element, "BaseUnit", {k: str(v) for k, v in _BASE_UNITS[unit].items()})
    position = list(root).index(variables)
    root.insert(position, definitions)
    if experiment:
        names = {"StartTime": "startTime", "StopTime": "stopTime", "Tolerance": "tolerance", "Interval": "stepSize"}
        attrs = {names[k]: repr(float(v)) for k, v in experiment.items() if k in names}
        root.insert(position + 1, ET.Element("DefaultExperiment", attrs))

    # States start at their given values (initial="exact"), so they are no initial unknowns.
    exact = {v.get("valueReference") for v in variables if v.get("initial") == "exact"}
    structure = root.find("ModelStructure")
    for element in list(structure):
        if element.tag == "InitialUnknown" and element.get("valueReference") in exact:
            structure.remove(element)
    # casadi draws a random token; the binary never checks it, so derive it from the
    # description itself and two builds of the same sources agree.
    root.set("instantiationToken", "")
    stamp = root.attrib.pop("generationDateAndTime", None)
    ET.indent(root, space="  ")
    token = hashlib.sha256(ET.tostring(root, encoding="utf-8")).hexdigest()[:32]
    root.set("instantiationToken", token)
    if stamp is not None:
        root.set("generationDateAndTime", stamp)
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8") + b"\n"


def main_build(model_name: str, output: str | None, backend: str) -> Path:
    start = time.perf_counter()
    path = build_fmu(model_name, output, backend=backend)
    print(f"built {path} in {time.perf_counter() - start:.2f} s")
    return path
