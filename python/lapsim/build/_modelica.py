"""Read the Modelica library and flatten one model with pymoca.

This is the front half of the FMU build: Modelica text -> a flat implicit DAE whose only
free parameters are the model's top-level parameters, all scalar. ``lapsim.build._causalize``
turns that into explicit ODEs, ``lapsim.build._fmu_build`` writes the FMU.

pymoca 0.12 predates casadi 3.8, so two small shims are applied while it runs: ``/``
maps to ``MX.__truediv__`` (``__div__`` is gone) and Modelica function names with dots
are made legal casadi function names.
"""

from __future__ import annotations

import contextlib
import re
import types
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from lapsim.build._sources import LIBRARY_NAME, MODELICA_DIR, source_files, source_hash  # noqa: F401 (re-exported)
from lapsim.errors import BuildError

# Constructs that pymoca or the causalization cannot carry into an FMU, with the reason.
_UNSUPPORTED = {
    "when": "'when' clauses are not supported: put discrete decisions in the Python driver",
    "pre": "'pre()' is not supported: the model must be purely continuous",
    "reinit": "'reinit()' is not supported: the model must be purely continuous",
    "algorithm": None,  # allowed inside functions only, checked separately
}


@dataclass
class FlatVariable:
    name: str
    symbol: ca.MX
    start: float = 0.0
    unit: str = ""
    description: str = ""


@dataclass
class FlatModel:
    """Flat implicit DAE ``residuals(der(x), x, z, u, p) = 0`` with scalar top-level parameters."""

    name: str
    states: list[FlatVariable]
    derivatives: list[ca.MX]  # der(x) symbols, same order as states
    algebraics: list[FlatVariable]
    inputs: list[FlatVariable]
    outputs: list[str]  # names of algebraics (or states) that are top-level outputs
    parameters: list[FlatVariable]
    residuals: list[ca.MX]
    descriptions: dict[str, str] = field(default_factory=dict)
    experiment: dict[str, float] = field(default_factory=dict)
    assertions: dict[str, str] = field(default_factory=dict)  # check variable -> message


# pymoca 0.12 cannot flatten assert(); each is rewritten as a 0/1 check variable
# ``lapsim_assert_<k> = if condition then 1 else 0`` and enforced by the FMU runtime.
ASSERT_PREFIX = "lapsim_assert_"
_ASSERT = re.compile(r'\bassert\s*\(\s*(?P<condition>[^;"]*?)\s*,\s*"(?P<message>[^"]*)"\s*\)\s*;', re.S)


def _lift_asserts(text: str, where, messages: dict[str, str]) -> str:
    """Rewrite each ``assert(condition, "message");`` of one class file as a check variable,
    keeping the line count so that errors still name the right line."""
    declarations = []

    def lift(match: re.Match) -> str:
        name = f"{ASSERT_PREFIX}{len(messages) + 1}"
        messages[name] = f"{match.group('message')} ({where})"
        declarations.append(f"Real {name};")
        newlines = "\n" * match.group(0).count("\n")
        return f"{name} = if {match.group('condition')} then 1 else 0;{newlines}"

    text = _ASSERT.sub(lift, text)
    if declarations:
        text = re.sub(r"^(\s*)equation\b", lambda m: m.group(1) + " ".join(declarations) + " equation", text,
                      count=1, flags=re.M)
    return text


def _strip_comments_and_strings(text: str) -> str:
    """Blank out comments and string literals, keeping line breaks so line numbers survive."""

    def blank(match: re.Match) -> str:
        return re.sub(r"[^\n]", " ", match.group(0))

    return re.sub(r'//[^\n]*|/\*.*?\*/|"(?:\\.|[^"\\])*"', blank, text, flags=re.S)


def parse_library(library: Path, assertions: dict[str, str] | None = None):
    """Parse every file on its own, so errors name the file and line, and reject unsupported
    constructs. Returns the merged pymoca tree; the messages of the lifted asserts go into
    ``assertions``."""
    import pymoca.parser

    library = Path(library)
    files = source_files(library)
    if not files:
        raise BuildError(f"{library}: no Modelica (.mo) files found")
    tree = None
    for path in files:
        text = path.read_text(encoding="utf-8")
        where = path.relative_to(library.parent) if library.parent in path.parents else path
        try:
            lifted = _lift_asserts(text, where, assertions if assertions is not None else {})
            parsed = pymoca.parser.parse(lifted, bypass_cache=True)
        except pymoca.parser.ModelicaSyntaxError as error:
            match = re.search(r"line (\d+)", str(error))
            line = match.group(1) if match else "?"
            message = re.sub(r"\s*\(input, line \d+\)", "", str(error))
            raise BuildError(f"{where}:{line}: Modelica syntax error: {message}") from None
        code = _strip_comments_and_strings(text)
        is_function = re.search(r"^\s*(?:\w+\s+)*function\s", code, flags=re.M) is not None
        for number, line in enumerate(code.splitlines(), start=1):
            for word, reason in _UNSUPPORTED.items():
                if word == "algorithm":
                    if re.search(r"\balgorithm\b", line) and not is_function:
                        raise BuildError(
                            f"{where}:{number}: 'algorithm' sections are supported in functions only"
                        )
                    continue
                pattern = rf"\b{word}\s*\(" if word in ("pre", "reinit") else rf"\b{word}\b"
                if re.search(pattern, line) and not re.search(rf"\bend\s+{word}\b", line):
                    raise BuildError(f"{where}:{number}: {reason}")
        if parsed is None:
            raise BuildError(f"{where}: pymoca could not parse this file")
        if tree is None:
            tree = parsed
        else:
            tree.extend(parsed)
    return tree


def _declared_causality(tree, model_name: str) -> dict[str, str]:
    """input/output prefixes of the model's own and inherited declarations, by name."""
    node = tree
    for part in model_name.split("."):
        node = node.classes[part]
    causality = {}
    for clause in node.extends:
        causality.update(_declared_causality(tree, str(clause.component)))
    causality.update({
        name: prefix
        for name, symbol in node.symbols.items()
        for prefix in ("input", "output")
        if prefix in symbol.prefixes
    })
    return causality


@contextlib.contextmanager
def _pymoca_shims(tree, model_name: str):
    import pymoca.backends.casadi.generator as generator

    shimmed = types.ModuleType("casadi_for_pymoca")
    shimmed.__dict__.update(ca.__dict__)
    shimmed.Function = lambda name, *args, **kw: ca.Function(name.replace(".", "_"), *args, **kw)
    causality = _declared_causality(tree, model_name)
    original_flatten = generator.flatten

    def flatten_keeping_causality(ast_tree, component_ref):
        # pymoca drops input/output from top-level declarations of derived types
        # (type Force = Real(...)); put them back from the declarations.
        flat = original_flatten(ast_tree, component_ref)
        for flat_class in flat.classes.values():
            for name, prefix in causality.items():
                symbol = flat_class.symbols.get(name)
                if symbol is not None and prefix not in symbol.prefixes:
                    symbol.prefixes.append(prefix)
        return flat

    saved = generator.ca, generator.OP_MAP["/"], generator.flatten
    generator.ca, generator.OP_MAP["/"], generator.flatten = shimmed, "__truediv__", flatten_keeping_causality
    try:
        yield
    finally:
        generator.ca, generator.OP_MAP["/"], generator.flatten = saved


def _model_file(library: Path, model_name: str) -> Path:
    parts = model_name.split(".")
    if parts[0] != library.name:
        raise BuildError(f"model {model_name!r} is not in library {library.name!r}")
    path = library.joinpath(*parts[1:]).with_suffix(".mo")
    if not path.is_file():
        raise BuildError(f"model {model_name!r} not found: no file {path}")
    return path


def _annotations(path: Path) -> tuple[dict[str, str], dict[str, float]]:
    """Description strings of the top-level declarations, and the experiment annotation."""
    text = _strip_comments_and_strings_keep_strings(path.read_text(encoding="utf-8"))
    descriptions = {
        m.group(1): m.group(2)
        for m in re.finditer(r"\b(\w+)(?:\[[^\]]*\])?(?:\([^;]*?\))?(?:\s*=\s*[^;\"]*?)?\s+\"([^\"]*)\"\s*;", text)
    }
    experiment = {}
    found = re.search(r"experiment\s*\(([^)]*)\)", text)
    if found:
        for key, value in re.findall(r"(\w+)\s*=\s*([-+0-9.eE]+)", found.group(1)):
            experiment[key] = float(value)
    return descriptions, experiment


def _strip_comments_and_strings_keep_strings(text: str) -> str:
    return re.sub(r"//[^\n]*|/\*.*?\*/", "", text, flags=re.S)


def flatten(model_name: str, library: Path = MODELICA_DIR / LIBRARY_NAME) -> FlatModel:
    """Flatten ``model_name`` (e.g. ``LapSim.Vehicles.PointMassCar``) to a :class:`FlatModel`."""
    from pymoca.backends.casadi.api import generate_model

    library = Path(library)
    if not library.is_dir():
        raise BuildError(f"Modelica library not found: {library}")
    model_path = _model_file(library, model_name)
    assertions: dict[str, str] = {}
    tree = parse_library(library, assertions)
    try:
        with _pymoca_shims(tree, model_name):
            model = generate_model(tree, model_name, {"replace_constants": True})
    except BuildError:
        raise
    except Exception as error:  # pymoca raises bare Exceptions for semantic errors
        first = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        if "is not an array" in first:
            first += " (pymoca loses the dimensions of arrays of derived types: declare Real x[n](each unit = ...))"
        raise BuildError(f"{model_path}: pymoca cannot flatten {model_name}: {first}") from None

    descriptions, experiment = _annotations(model_path)
    flat = _to_flat_model(model, model_name, descriptions, experiment)
    # each instance of a class gets its own check: comp.lapsim_assert_3 -> message 3
    for a in flat.algebraics:
        local = a.name.rsplit(".", 1)[-1]
        if local in assertions:
            flat.assertions[a.name] = f"{assertions[local]} [{a.name.rsplit('.', 1)[0] if '.' in a.name else model_name}]"
    return flat


def _numeric(value) -> np.ndarray | None:
    try:
        array = np.array(ca.DM(value) if isinstance(value, (ca.MX, ca.DM)) else value, dtype=float)
    except (RuntimeError, TypeError, ValueError, NotImplementedError):
        return None
    return array.reshape(-1)


def _as_mx(value, shape) -> ca.MX:
    if isinstance(value, ca.MX):
        return value
    return ca.MX(ca.DM(np.array(value, dtype=float).reshape(shape)))


def _resolve_nested(symbols, values, top_symbols, top_values, model_name):
    """Component parameters in terms of the top-level ones: substitute until none is left.

    Each is a literal or an expression of other parameters (``body.m = mass``); a chain
    resolves in as many rounds as it is long, a cycle never does.
    """
    if not symbols:
        return [], []
    expressions = [_as_mx(v, s.shape) for s, v in zip(symbols, values)]
    nested = ca.vertcat(*symbols)
    for _ in range(len(symbols) + 1):
        expressions = ca.substitute(expressions, symbols + top_symbols, expressions + top_values)
        if not any(ca.depends_on(e, nested) for e in expressions):
            return list(symbols), expressions
    cyclic = ", ".join(s.name() for s, e in zip(symbols, expressions) if ca.depends_on(e, nested))
    raise BuildError(f"{model_name}: parameters bound to each other in a cycle: {cyclic}")


def _to_flat_model(model, model_name: str, descriptions, experiment) -> FlatModel:
    # Top-level parameters (no dot) stay tunable and are scalarized; every component
    # parameter is bound to an expression of those, or to a literal, and is substituted.
    top_symbols, top_values, parameters = [], [], []
    nested_symbols, nested_values = [], []
    for variable in model.parameters:
        name = variable.symbol.name()
        if "." not in name:
            values = _numeric(variable.value)
            if values is None or values.size != variable.symbol.numel():
                raise BuildError(f"{model_name}: top-level parameter {name!r} needs a numeric default value")
            if variable.symbol.numel() == 1:
                scalars = [variable.symbol]
                names = [name]
            else:
                names = [f"{name}[{i + 1}]" for i in range(variable.symbol.numel())]
                scalars = [ca.MX.sym(n) for n in names]
            for scalar_name, scalar, value in zip(names, scalars, values):
                parameters.append(
                    FlatVariable(scalar_name, scalar, float(value), getattr(variable, "unit", "") or "", descriptions.get(name, ""))
                )
            top_symbols.append(variable.symbol)
            top_values.append(ca.vertcat(*scalars) if len(scalars) > 1 else scalars[0])
        else:
            nested_symbols.append(variable.symbol)
            nested_values.append(variable.value)

    nested_from, nested_to = _resolve_nested(nested_symbols, nested_values, top_symbols, top_values, model_name)
    substitute_from = top_symbols + nested_from
    substitute_to = top_values + nested_to

    def bind(expressions):
        return ca.substitute(list(expressions), substitute_from, substitute_to)

    residuals = []
    for equation in bind([ca.MX(e) for e in model.equations]):
        residuals.extend(ca.vertsplit(ca.vec(equation)))
    if model.initial_equations:
        raise BuildError(f"{model_name}: 'initial equation' sections are not supported; use start values")

    def variable(v) -> FlatVariable:
        name = v.symbol.name()
        start = _numeric(v.start)
        return FlatVariable(
            name, v.symbol, float(start[0]) if start is not None and start.size else 0.0,
            getattr(v, "unit", "") or "", descriptions.get(name, ""),
        )

    states = [variable(v) for v in model.states]
    derivatives = [d.symbol for d in model.der_states]
    algebraics = [variable(v) for v in model.alg_states]
    inputs = [variable(v) for v in model.inputs]
    outputs = list(model.outputs)
    return FlatModel(
        name=model_name,
        states=states,
        derivatives=derivatives,
        algebraics=algebraics,
        inputs=inputs,
        outputs=outputs,
        parameters=parameters,
        residuals=residuals,
        descriptions=descriptions,
        experiment=experiment,
    )
