"""Build FMUs from the Modelica library: ``lapsim build-fmu``.

With OpenModelica's ``omc`` on PATH the build uses it (``buildModelFMU``, ME and CS).
Otherwise: pymoca flattens (``lapsim.build._modelica``), ``lapsim.build._causalize`` solves for der(x),
and ``lapsim.build._fmi_export`` writes FMI 3.0 and FMI 2.0 FMUs, each with Model Exchange and
Co-Simulation, from one CasADi code generation and one compile of the shared runtime.

Every FMU carries the SHA-256 of the Modelica sources in
``extra/org.lapsim.build/sources.sha256`` (and in the model description's ``version``), so a
stale FMU can be detected, and the archive is written with fixed timestamps through a
temporary file, so a failed build never leaves half an FMU behind and a rebuild of
unchanged sources is byte-identical.

``VARIANTS`` is the build's table of models: ``lapsim build-fmu --all`` builds each row.
"""

from __future__ import annotations

import io
import os
import shutil
import subprocess
import tempfile
import time
import zipfile
from pathlib import Path

from lapsim import __version__
from lapsim._io import atomic_write_bytes
from lapsim.errors import BuildError
from lapsim.build._causalize import causalize
from lapsim.build._fmi_export import (ExportedModel, compile_binaries, export_model, instantiation_token, model_header,
                                      target_for)
from lapsim.build._modelica import flatten
from lapsim.build._sources import (  # noqa: F401 (re-exported)
    DEFAULT_MODEL,
    EXTENDED_MODEL,
    FMI_VERSIONS,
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
    fmi_version: str = "3.0",
) -> Path:
    """Compile ``model_name`` to one FMU (ME and CS) at ``output`` and return its path."""
    output = Path(output) if output is not None else default_fmu_path(model_name, fmi_version)
    return build_fmus(model_name, {fmi_version: output}, library, backend)[0]


def build_fmus(
    model_name: str,
    outputs: dict[str, str | os.PathLike] | None = None,
    library: str | os.PathLike = MODELICA_DIR / LIBRARY_NAME,
    backend: str = "auto",
) -> list[Path]:
    """Build ``model_name`` once for several FMI versions: ``{"3.0": path, "2.0": path}``.

    Without ``outputs`` both versions go to their default places under fmu/. Every FMU is
    written only after all of them compiled, each through a temporary file.
    """
    library = Path(library)
    if outputs is None:
        outputs = {v: default_fmu_path(model_name, v) for v in FMI_VERSIONS}
    targets = [target_for(v) for v in outputs]
    if backend not in ("auto", "omc", "casadi"):
        raise BuildError(f"unknown build backend {backend!r}: use auto, omc or casadi")
    if backend == "omc" or (backend == "auto" and shutil.which("omc")):
        if not shutil.which("omc"):
            raise BuildError("backend 'omc' requested but omc is not on PATH")
        archives = {t.version: _build_with_omc(model_name, library, t.version) for t in targets}
    else:
        archives = _build_with_casadi(model_name, library, targets)
    written = []
    for version, output in outputs.items():
        members = archives[version]
        members[HASH_MEMBER] = (source_hash(library) + "\n").encode()
        written.append(atomic_write_bytes(Path(output), _zip(members)))
    return written


def _zip(members: dict[str, bytes]) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        for name in sorted(members):
            info = zipfile.ZipInfo(name, date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            archive.writestr(info, members[name])
    return buffer.getvalue()


def _build_with_omc(model_name: str, library: Path, fmi_version: str) -> dict[str, bytes]:
    identifier = fmu_identifier(model_name)
    with tempfile.TemporaryDirectory(prefix="lapsim-omc-") as work:
        script = Path(work) / "build.mos"
        script.write_text(
            f'loadFile("{(library / "package.mo").as_posix()}"); getErrorString();\n'
            f'buildModelFMU({model_name}, version="{fmi_version}", fmuType="me_cs", fileNamePrefix="{identifier}"); '
            "getErrorString();\n"
        )
        result = subprocess.run(["omc", script.name], cwd=work, capture_output=True, text=True)
        fmu = Path(work) / f"{identifier}.fmu"
        if result.returncode != 0 or not fmu.is_file():
            detail = (result.stdout + result.stderr).strip().splitlines()
            raise BuildError(f"omc failed to build {model_name}: {detail[-1] if detail else 'no output'}")
        with zipfile.ZipFile(fmu) as archive:
            return {name: archive.read(name) for name in archive.namelist() if not name.endswith("/")}


def generation_date() -> str | None:
    """``generationDateAndTime`` from SOURCE_DATE_EPOCH, or none at all.

    The attribute is optional in FMI 2 and 3. The build clock, the files' modification times
    or a commit date would each change fmu/ on a rebuild of unchanged sources (a fresh
    checkout has new mtimes; committing changes the commit date), so without an explicit
    SOURCE_DATE_EPOCH (reproducible-builds.org) the FMU carries no date.
    """
    epoch = os.environ.get("SOURCE_DATE_EPOCH")
    if epoch is None:
        return None
    try:
        stamp = time.gmtime(int(epoch))
    except (ValueError, OverflowError, OSError):
        raise BuildError(f"SOURCE_DATE_EPOCH={epoch!r} is not a Unix time in seconds") from None
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", stamp)


def _build_with_casadi(model_name: str, library: Path, targets) -> dict[str, dict[str, bytes]]:
    import casadi as ca
    import pymoca

    model = causalize(flatten(model_name, library))
    identifier = fmu_identifier(model_name)
    _expand_to_scalar_graph(model)
    variables, model_c, counts, sizes = export_model(model, identifier, _INPUT_RANGES, _BASE_UNITS)
    unknown = sorted({v.unit for v in variables if v.unit} - set(_BASE_UNITS))
    if unknown:
        raise BuildError(f"{model_name}: no SI definition for unit(s) {', '.join(unknown)}")
    sources_sha256 = source_hash(library)
    token = instantiation_token({"lapsim_model.c": model_c}, variables, sources_sha256)
    exported = ExportedModel(
        identifier=identifier,
        model_name=model_name,
        variables=variables,
        sources={"lapsim_model.c": model_c, "lapsim_model.h": model_header(variables, counts, sizes, token, identifier, model.check_messages)},
        token=token,
        experiment=model.experiment,
        units=_BASE_UNITS,
        generation_tool=f"lapsim {__version__} (pymoca {pymoca.__version__}, CasADi {ca.__version__})",
        version=f"modelica-sha256:{sources_sha256}",
        generation_date=generation_date(),
    )
    with tempfile.TemporaryDirectory(prefix="lapsim-fmu-") as work:
        binaries = compile_binaries(exported, targets, Path(work))
    return {t.version: t.members(exported, binaries[t.version_tag]) for t in targets}


def _expand_to_scalar_graph(model) -> None:
    """Rewrite the model's expressions as one call of an SX (scalar) function.

    pymoca unrolls a Modelica ``for`` loop into nested ``map`` calls that each evaluate
    every iteration; expanding to SX keeps only the operations an output needs, which
    makes the generated C code several times faster.
    """
    import casadi as ca

    symbols = [v.symbol for v in model.states + model.inputs + model.parameters]
    names = list(model.outputs)
    expressions = (list(model.state_derivatives) + [model.outputs[n] for n in names] + list(model.event_indicators)
                   + list(model.checks))
    expanded = ca.Function("lapsim_model", symbols, expressions).expand()
    results = expanded.call(symbols)
    n_x, n_y, n_z = len(model.state_derivatives), len(names), len(model.event_indicators)
    model.state_derivatives = results[:n_x]
    model.outputs = dict(zip(names, results[n_x : n_x + n_y]))
    model.event_indicators = results[n_x + n_y : n_x + n_y + n_z]
    model.checks = results[n_x + n_y + n_z :]


def main_build(model_name: str, output: str | None, backend: str) -> list[Path]:
    """``lapsim build-fmu``: both FMI versions to fmu/, or FMI 3.0 to ``output``."""
    start = time.perf_counter()
    paths = [build_fmu(model_name, output, backend=backend)] if output else build_fmus(model_name, backend=backend)
    for path in paths:
        print(f"built {path}")
    print(f"{model_name}: {time.perf_counter() - start:.2f} s")
    return paths
