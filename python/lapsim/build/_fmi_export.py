"""Write an explicit model (``lapsim.build.causalize``) as FMI 2.0 and FMI 3.0 FMUs, ME and CS.

CasADi generates C for one function ``(x, u, p) -> (der(x), y, z)``; a hand-written
runtime (``data/fmi/lapsim_core.c``: value references, modes, an embedded Dormand-Prince
5(4) solver with zero-crossing location for co-simulation, FMU state) serves both FMI
versions, and one small adapter per version (``lapsim_fmi2.c``, ``lapsim_fmi3.c``) maps
the standard's entry points onto it. What differs between the versions on the Python side
(model description, file layout) lives in the :class:`Fmi2` and :class:`Fmi3` classes.

Value references: 0 is ``time``, then parameters, inputs, states, outputs, state
derivatives and event indicators, in that order (``lapsim_model.h`` has the offsets).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import fmpy

from lapsim.errors import BuildError

RUNTIME_DIR = Path(__file__).resolve().parents[1] / "data" / "fmi"
RUNTIME_SOURCES = ("lapsim_core.h", "lapsim_core.c")
PLATFORM = "x86_64-linux"
# -fvisibility=hidden: only the fmi2*/fmi3* entry points (marked by the standard headers)
# are exported; -lm: the binary names libm itself, so a host need not have loaded it.
CFLAGS = ["-std=c99", "-O2", "-fPIC", "-fvisibility=hidden", "-Wall"]
LDFLAGS = ["-shared", "-Wl,--no-undefined", "-s"]
LIBS = ["-lm"]


@dataclass
class Variable:
    name: str
    value_reference: int
    kind: str  # independent, parameter, input, state, output, derivative, indicator
    start: float | None = None
    unit: str = ""
    description: str = ""
    minimum: float | None = None
    maximum: float | None = None
    state_reference: int | None = None  # for a derivative: its state's value reference
    dependencies: tuple[int, ...] | None = None  # value references of the states/inputs it depends on


@dataclass
class ExportedModel:
    """Everything both FMI versions need: variables, generated C, build facts."""

    identifier: str
    model_name: str
    variables: list[Variable]
    sources: dict[str, bytes]  # generated C: lapsim_model.c, lapsim_model.h
    token: str
    experiment: dict[str, float]
    units: dict[str, dict[str, int]]
    generation_tool: str
    version: str
    generation_date: str | None


def _c_double(value: float) -> str:
    return repr(float(value))


def export_model(model, identifier: str, input_ranges: dict, units: dict) -> tuple[list[Variable], bytes, dict, dict]:
    """Value references, the generated model C, the variable counts and CasADi's work sizes
    for an :class:`ExplicitModel`."""
    import casadi as ca

    states = [v.symbol for v in model.states]
    inputs = [v.symbol for v in model.inputs]
    params = [v.symbol for v in model.parameters]
    outputs = list(model.outputs.values())
    x, u, p = ca.vertcat(*states), ca.vertcat(*inputs), ca.vertcat(*params)
    dx, y, z = ca.vertcat(*model.state_derivatives), ca.vertcat(*outputs), ca.vertcat(*model.event_indicators)
    checks = ca.vertcat(*model.checks)
    function = ca.Function("lsm_model_eval", [x, u, p], [dx, y, z, checks], ["x", "u", "p"],
                           ["dx", "y", "z", "checks"]).expand()

    variables = [Variable("time", 0, "independent")]
    for v in model.parameters:
        variables.append(Variable(v.name, len(variables), "parameter", v.start, v.unit, v.description))
    for v in model.inputs:
        low, high = input_ranges.get(v.name, (None, None))
        variables.append(Variable(v.name, len(variables), "input", v.start, v.unit, v.description, low, high))
    state_refs = []
    for v in model.states:
        state_refs.append(len(variables))
        variables.append(Variable(v.name, len(variables), "state", v.start, v.unit, v.description,
                                  dependencies=(len(variables),)))
    known = ca.vertcat(x, u)
    known_refs = state_refs + [variables[1 + len(params) + i].value_reference for i in range(len(inputs))]

    def depends(expression) -> tuple[int, ...]:
        sparsity = ca.jacobian_sparsity(expression, known) if known.numel() else None
        if sparsity is None:
            return ()
        return tuple(known_refs[j] for j in sorted(set(sparsity.get_col())))

    for name, expression in model.outputs.items():
        v = model.output_variables[name]
        variables.append(Variable(name, len(variables), "output", None, v.unit, v.description,
                                  dependencies=depends(expression)))
    for v, ref, derivative in zip(model.states, state_refs, model.state_derivatives):
        unit = f"{v.unit}/s".replace("/s/s", "/s2") if v.unit else ""
        variables.append(Variable(f"der({v.name})", len(variables), "derivative", None, unit if unit in units else "",
                                  state_reference=ref, dependencies=depends(derivative)))
    for k, indicator in enumerate(model.event_indicators):
        variables.append(Variable(f"event_indicator[{k + 1}]", len(variables), "indicator", None,
                                  description="zero crossing of a switch (if, abs, min, max) of the model",
                                  dependencies=depends(indicator)))

    with tempfile.TemporaryDirectory(prefix="lapsim-cg-") as work:
        generator = ca.CodeGenerator("lapsim_model.c", {"casadi_real": "double", "casadi_int": "long", "prefix": "lsm_"})
        generator.add(function)
        generator.generate(work + os.sep)
        model_c = (Path(work) / "lapsim_model.c").read_bytes()
    counts = {"NX": len(states), "NU": len(inputs), "NP": len(params), "NY": len(outputs), "NZ": len(model.event_indicators),
              "NCHECK": len(model.checks)}
    sizes = {"SZ_ARG": function.sz_arg(), "SZ_RES": function.sz_res(), "SZ_IW": function.sz_iw(), "SZ_W": function.sz_w()}
    return variables, model_c, counts, sizes


def _c_string(text: str) -> str:
    ascii_text = text.encode("ascii", "replace").decode()
    return '"' + ascii_text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def model_header(variables: list[Variable], counts: dict, sizes: dict, token: str, identifier: str,
                 check_messages=()) -> bytes:
    starts = [0.0 if v.start is None else v.start for v in variables]
    messages = [_c_string(m) for m in check_messages] or ['""']
    lines = [
        f"/* {identifier}: layout of the generated model, read by lapsim_core.c. Generated by lapsim. */",
        "#ifndef LAPSIM_MODEL_H", "#define LAPSIM_MODEL_H",
        f'#define LSM_TOKEN "{token}"',
        *(f"#define LSM_{k} {v}" for k, v in counts.items()),
        *(f"#define LSM_{k} {v}" for k, v in sizes.items()),
        "#define LSM_VR_TIME 0UL",
        "#define LSM_VR_P 1UL",
        "#define LSM_VR_U (LSM_VR_P + LSM_NP)",
        "#define LSM_VR_X (LSM_VR_U + LSM_NU)",
        "#define LSM_VR_Y (LSM_VR_X + LSM_NX)",
        "#define LSM_VR_DX (LSM_VR_Y + LSM_NY)",
        "#define LSM_VR_Z (LSM_VR_DX + LSM_NX)",
        "#define LSM_NVR (LSM_VR_Z + LSM_NZ)",
        "/* start values by value reference (0 for calculated variables) */",
        "static const double lsm_start[LSM_NVR] = {",
        *(f"    {_c_double(s)}, /* {v.value_reference}: {v.name} */" for s, v in zip(starts, variables)),
        "};",
        "/* what each parameter check (a Modelica assert) says when it fails */",
        "static const char *const lsm_check_messages[] = {",
        *(f"    {m}," for m in messages),
        "};",
        "int lsm_model_eval(const double **arg, double **res, long *iw, double *w, int mem);",
        "#endif", "",
    ]
    return "\n".join(lines).encode()


def compile_binaries(exported: ExportedModel, targets, work: Path) -> dict[str, bytes]:
    """Compile the shared objects once and link one shared library per FMI version."""
    if shutil.which("gcc") is None:
        raise BuildError("gcc is not on PATH: it is needed to compile the FMU")
    include = Path(fmpy.__file__).parent / "c-code"
    for name, data in exported.sources.items():
        (work / name).write_bytes(data)
    for name in RUNTIME_SOURCES + tuple(t.adapter for t in targets):
        shutil.copy(RUNTIME_DIR / name, work / name)

    def run(*commands):
        # the compilations are independent: run them side by side
        running = [(c, subprocess.Popen(c, cwd=work, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True))
                   for c in commands]
        for command, process in running:
            output, _ = process.communicate()
            if process.returncode != 0:
                detail = [line for line in output.splitlines() if line.strip()]
                raise BuildError(f"{exported.model_name}: C compilation failed: {detail[0] if detail else command}")

    common = ["lapsim_model.c", "lapsim_core.c"]
    run(*[["gcc", *CFLAGS, "-I.", f"-I{include}", "-c", source, "-o", source.replace(".c", ".o")]
          for source in common + [t.adapter for t in targets]])
    binaries = {}
    for target in targets:
        library = f"{target.version_tag}.so"
        objects = [s.replace(".c", ".o") for s in common + [target.adapter]]
        run(["gcc", *LDFLAGS, "-o", library, *objects, *LIBS])
        binaries[target.version_tag] = (work / library).read_bytes()
    return binaries


def instantiation_token(exported_sources: dict[str, bytes], variables: list[Variable], version: str) -> str:
    """A GUID-shaped digest of everything the binary and description must agree on."""
    digest = hashlib.sha256(version.encode())
    digest.update(exported_sources["lapsim_model.c"])
    for v in variables:
        digest.update(f"{v.value_reference}:{v.name}:{v.kind}:{v.start!r}\0".encode())
    h = digest.hexdigest()
    return "{" + f"{h[:8]}-{h[8:12]}-{h[12:16]}-{h[16:20]}-{h[20:32]}" + "}"


def _number(value: float) -> str:
    return repr(float(value))


def _finish_xml(root: ET.Element) -> bytes:
    ET.indent(root, space="  ")
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8") + b"\n"


class _FmiVersion:
    """What one FMI version needs: its model description, its adapter and where it goes."""

    version: str
    version_tag: str
    adapter: str
    log_categories = (("logStatusError", "errors: bad value references, illegal calls, failed evaluations"),
                      ("logStatusWarning", "warnings of the embedded co-simulation solver"))

    def source_files(self, exported: ExportedModel) -> list[str]:
        return ["lapsim_model.c", "lapsim_model.h", *RUNTIME_SOURCES, self.adapter]

    def members(self, exported: ExportedModel, binary: bytes) -> dict[str, bytes]:
        members = {
            "modelDescription.xml": self.model_description(exported),
            f"binaries/{self.platform}/{exported.identifier}.so": binary,
        }
        for name in self.source_files(exported):
            data = exported.sources.get(name)
            members[f"sources/{name}"] = data if data is not None else (RUNTIME_DIR / name).read_bytes()
        return members

    def _root(self, exported: ExportedModel, token_attribute: str) -> ET.Element:
        attrs = {
            "fmiVersion": self.version,
            "modelName": exported.model_name,
            token_attribute: exported.token,
            "description": f"{exported.model_name} from the lapsim Modelica library",
            "generationTool": exported.generation_tool,
            "version": exported.version,
            "variableNamingConvention": "flat",
        }
        if exported.generation_date:
            attrs["generationDateAndTime"] = exported.generation_date
        return ET.Element("fmiModelDescription", attrs)

    def _units_and_experiment(self, root: ET.Element, exported: ExportedModel) -> None:
        units = sorted({v.unit for v in exported.variables if v.unit})
        if units:
            definitions = ET.SubElement(root, "UnitDefinitions")
            for unit in units:
                element = ET.SubElement(definitions, "Unit", name=unit)
                ET.SubElement(element, "BaseUnit", {k: str(v) for k, v in exported.units[unit].items()})
        self._log_categories(root)
        names = {"StartTime": "startTime", "StopTime": "stopTime", "Tolerance": "tolerance", "Interval": "stepSize"}
        attrs = {names[k]: _number(v) for k, v in exported.experiment.items() if k in names}
        if attrs:
            ET.SubElement(root, "DefaultExperiment", attrs)

    def _log_categories(self, root: ET.Element) -> None:
        categories = ET.SubElement(root, "LogCategories")
        for name, description in self.log_categories:
            ET.SubElement(categories, "Category", name=name, description=description)


class Fmi3(_FmiVersion):
    version = "3.0"
    version_tag = "fmi3"
    adapter = "lapsim_fmi3.c"
    platform = PLATFORM
    subdirectory = ""

    def model_description(self, exported: ExportedModel) -> bytes:
        root = self._root(exported, "instantiationToken")
        capabilities = {"modelIdentifier": exported.identifier, "canGetAndSetFMUState": "true",
                        "canSerializeFMUState": "true"}
        ET.SubElement(root, "ModelExchange", dict(capabilities, needsCompletedIntegratorStep="false"))
        ET.SubElement(root, "CoSimulation", dict(capabilities, canHandleVariableCommunicationStepSize="true",
                                                  hasEventMode="false"))
        self._units_and_experiment(root, exported)
        variables = ET.SubElement(root, "ModelVariables")
        for v in exported.variables:
            attrs = {"name": v.name, "valueReference": str(v.value_reference)}
            if v.description:
                attrs["description"] = v.description
            attrs.update({
                "independent": {"causality": "independent", "variability": "continuous"},
                "parameter": {"causality": "parameter", "variability": "tunable"},
                "input": {"causality": "input"},
                "state": {"causality": "output", "initial": "exact"},
                "output": {"causality": "output"},
                "derivative": {"causality": "local", "derivative": str(v.state_reference)},
                "indicator": {"causality": "local"},
            }[v.kind])
            if v.start is not None:
                attrs["start"] = _number(v.start)
            if v.unit:
                attrs["unit"] = v.unit
            if v.minimum is not None:
                attrs["min"] = _number(v.minimum)
            if v.maximum is not None:
                attrs["max"] = _number(v.maximum)
            ET.SubElement(variables, "Float64", attrs)
        structure = ET.SubElement(root, "ModelStructure")

        def unknown(tag, v):
            attrs = {"valueReference": str(v.value_reference)}
            if v.dependencies is not None:
                attrs["dependencies"] = " ".join(map(str, v.dependencies))
            ET.SubElement(structure, tag, attrs)

        for v in exported.variables:
            if v.kind in ("state", "output"):
                unknown("Output", v)
        for v in exported.variables:
            if v.kind == "derivative":
                unknown("ContinuousStateDerivative", v)
        for v in exported.variables:
            if v.kind in ("output", "derivative"):
                ET.SubElement(structure, "InitialUnknown", valueReference=str(v.value_reference))
        for v in exported.variables:
            if v.kind == "indicator":
                unknown("EventIndicator", v)
        return _finish_xml(root)

    def members(self, exported: ExportedModel, binary: bytes) -> dict[str, bytes]:
        members = super().members(exported, binary)
        build = ET.Element("fmiBuildDescription", fmiVersion="3.0")
        configuration = ET.SubElement(build, "BuildConfiguration", modelIdentifier=exported.identifier)
        files = ET.SubElement(configuration, "SourceFileSet", language="C99")
        for name in self.source_files(exported):
            if name.endswith(".c"):
                ET.SubElement(files, "SourceFile", name=name)
        members["sources/buildDescription.xml"] = _finish_xml(build)
        return members


class Fmi2(_FmiVersion):
    version = "2.0"
    version_tag = "fmi2"
    adapter = "lapsim_fmi2.c"
    platform = "linux64"
    subdirectory = "fmi2"

    def model_description(self, exported: ExportedModel) -> bytes:
        root = self._root(exported, "guid")
        indicators = [v for v in exported.variables if v.kind == "indicator"]
        root.set("numberOfEventIndicators", str(len(indicators)))
        capabilities = {"modelIdentifier": exported.identifier, "canGetAndSetFMUstate": "true",
                        "canSerializeFMUstate": "true"}
        sources = [n for n in self.source_files(exported) if n.endswith(".c")]
        for tag, extra in (("ModelExchange", {"completedIntegratorStepNotNeeded": "true"}),
                           ("CoSimulation", {"canHandleVariableCommunicationStepSize": "true"})):
            element = ET.SubElement(root, tag, dict(capabilities, **extra))
            files = ET.SubElement(element, "SourceFiles")
            for name in sources:
                ET.SubElement(files, "File", name=name)
        self._units_and_experiment(root, exported)
        # FMI 2 refers to variables by their 1-based position in ModelVariables.
        index = {v.value_reference: k + 1 for k, v in enumerate(exported.variables)}
        variables = ET.SubElement(root, "ModelVariables")
        for v in exported.variables:
            attrs = {"name": v.name, "valueReference": str(v.value_reference)}
            if v.description:
                attrs["description"] = v.description
            attrs.update({
                "independent": {"causality": "independent", "variability": "continuous"},
                "parameter": {"causality": "parameter", "variability": "tunable"},
                "input": {"causality": "input"},
                "state": {"causality": "output", "initial": "exact"},
                "output": {"causality": "output"},
                "derivative": {"causality": "local"},
                "indicator": {"causality": "local"},
            }[v.kind])
            scalar = ET.SubElement(variables, "ScalarVariable", attrs)
            real = {}
            if v.unit:
                real["unit"] = v.unit
            if v.minimum is not None:
                real["min"] = _number(v.minimum)
            if v.maximum is not None:
                real["max"] = _number(v.maximum)
            if v.start is not None:
                real["start"] = _number(v.start)
            if v.kind == "derivative":
                real["derivative"] = str(index[v.state_reference])
            ET.SubElement(scalar, "Real", real)
        structure = ET.SubElement(root, "ModelStructure")

        def unknowns(tag, kinds, with_dependencies=True):
            chosen = [v for v in exported.variables if v.kind in kinds]
            if not chosen:
                return
            group = ET.SubElement(structure, tag)
            for v in sorted(chosen, key=lambda v: index[v.value_reference]):
                attrs = {"index": str(index[v.value_reference])}
                if with_dependencies and v.dependencies is not None:
                    attrs["dependencies"] = " ".join(str(index[r]) for r in v.dependencies)
                ET.SubElement(group, "Unknown", attrs)

        unknowns("Outputs", ("state", "output"))
        unknowns("Derivatives", ("derivative",))
        unknowns("InitialUnknowns", ("output", "derivative"), with_dependencies=False)
        return _finish_xml(root)


FMI_TARGETS = (Fmi3(), Fmi2())


def target_for(fmi_version: str) -> _FmiVersion:
    """The adapter of one FMI version ("3.0" or "2.0")."""
    for target in FMI_TARGETS:
        if target.version == fmi_version:
            return target
    raise BuildError(f"unknown FMI version {fmi_version!r}: use 3.0 or 2.0")
