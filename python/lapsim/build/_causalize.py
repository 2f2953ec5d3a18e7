"""Causalization: solve the flat implicit DAE of ``lapsim.build._modelica`` for der(x) and the outputs.

The unknowns are the state derivatives and the algebraic variables. Their incidence
matrix is put in block-triangular form (casadi ``Sparsity.btf``, a Dulmage-Mendelsohn
decomposition) and the blocks are solved one after another. A block must be linear in
its own unknowns: a nonlinear algebraic loop needs a Newton solver inside the FMU, which
this path does not generate, so it is reported instead. There is no index reduction
either: a structurally singular system (a high-index DAE) is reported with the variables
that cannot be solved for.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import maximum_bipartite_matching

from lapsim.errors import BuildError
from lapsim.build._modelica import FlatModel, FlatVariable


@dataclass
class ExplicitModel:
    """ODE ``der(x) = f(x, u, p)`` with outputs ``y = g(x, u, p)``."""

    name: str
    states: list[FlatVariable]
    state_derivatives: list[ca.MX]
    inputs: list[FlatVariable]
    parameters: list[FlatVariable]
    outputs: dict[str, ca.MX]
    output_variables: dict[str, FlatVariable]
    event_indicators: list[ca.MX] = field(default_factory=list)
    experiment: dict[str, float] = field(default_factory=dict)
    # Modelica asserts: each expression is 1 when its condition holds; the message says what failed
    checks: list[ca.MX] = field(default_factory=list)
    check_messages: list[str] = field(default_factory=list)


def _sparsity_to_scipy(sp: ca.Sparsity) -> csr_matrix:
    rows, cols = sp.get_triplet()
    return csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(sp.size1(), sp.size2()))


def _alias_pairs(flat: FlatModel) -> dict[str, str]:
    """Top-level outputs that are plain copies of a state (``v = body.v``): output -> state."""
    states = {s.name: s.symbol for s in flat.states}
    outputs = {a.name: a.symbol for a in flat.algebraics if a.name in flat.outputs}
    pairs = {}
    for residual in flat.residuals:
        symbols = ca.symvar(residual)
        if len(symbols) != 2:
            continue
        names = {s.name() for s in symbols}
        output = next((n for n in names if n in outputs), None)
        state = next((n for n in names if n in states), None)
        if output is None or state is None or state in pairs.values():
            continue
        gradient = ca.Function("g", [ca.vertcat(*symbols)], [ca.jacobian(residual, ca.vertcat(*symbols))])
        value = ca.Function("r", [ca.vertcat(*symbols)], [residual])
        g_zero = np.array(gradient(ca.DM.zeros(2))).ravel()
        g_probe = np.array(gradient(ca.DM([1.7, -2.3]))).ravel()
        if float(value(ca.DM.zeros(2))) == 0.0 and np.allclose(g_zero, g_probe) and np.isclose(abs(g_zero[0]), abs(g_zero[1])) and g_zero[0] * g_zero[1] < 0:
            pairs[output] = state
    return pairs


def _solve_linear_block(jacobian: ca.MX, offset: ca.MX) -> ca.MX:
    """Solve ``jacobian @ z = -offset`` symbolically.

    MX ``solve`` would embed a numerical linear solver that cannot be expanded to the
    scalar graph the FMU is generated from; a symbolic QR on SX can.
    """
    symbols = ca.symvar(ca.vertcat(ca.vec(jacobian), offset))
    pieces = ca.Function("linear_block", symbols, [jacobian, offset]).expand()
    scalar_symbols = [ca.SX.sym(s.name(), s.sparsity()) for s in symbols]
    j_sx, offset_sx = pieces(*scalar_symbols)
    solve = ca.Function("linear_block_solution", scalar_symbols, [ca.solve(ca.densify(j_sx), -offset_sx)])
    return solve(*symbols)


def _describe(symbols) -> str:
    names = [s.name() for s in symbols]
    return ", ".join(names[:8]) + (", ..." if len(names) > 8 else "")


def causalize(flat: FlatModel) -> ExplicitModel:
    unknowns = list(flat.derivatives) + [a.symbol for a in flat.algebraics]
    n_eq, n_unknown = len(flat.residuals), len(unknowns)
    if n_eq != n_unknown:
        raise BuildError(
            f"{flat.name}: {n_eq} equations for {n_unknown} unknowns: the model is "
            + ("over" if n_eq > n_unknown else "under")
            + "-determined"
        )
    residual = ca.vertcat(*flat.residuals)
    z = ca.vertcat(*unknowns)
    incidence = ca.jacobian_sparsity(residual, z)

    matching = maximum_bipartite_matching(_sparsity_to_scipy(incidence), perm_type="row")
    unmatched = [unknowns[j] for j in np.flatnonzero(matching < 0)]
    if unmatched:
        raise BuildError(
            f"{flat.name}: high-index or singular DAE, no equation can be solved for "
            f"{_describe(unmatched)} (structural rank {n_unknown - len(unmatched)} < {n_unknown}); "
            "index reduction is not available: use velocity-based connectors (w/tau, v/f)"
        )

    n_blocks, rowperm, colperm, rowblock, colblock, _, _ = incidence.btf()
    blocks = [
        (rowperm[rowblock[b] : rowblock[b + 1]], colperm[colblock[b] : colblock[b + 1]])
        for b in range(n_blocks)
    ]
    dense = np.array(ca.DM(incidence, 1)) != 0

    def in_order(ordered):
        solved = set()
        for rows, cols in ordered:
            needed = set(np.flatnonzero(dense[rows].any(axis=0)))
            if not needed <= solved | set(cols):
                return False
            solved |= set(cols)
        return True

    if in_order(blocks):
        ordered = blocks
    elif in_order(blocks[::-1]):
        ordered = blocks[::-1]
    else:  # btf always gives one of the two triangular orders
        raise BuildError(f"{flat.name}: internal error: block triangular order not found")

    solved_symbols: list[ca.MX] = []
    solved_values: list[ca.MX] = []
    for rows, cols in ordered:
        block_unknowns = ca.vertcat(*[unknowns[c] for c in cols])
        block_residual = ca.vertcat(*[flat.residuals[r] for r in rows])
        if solved_symbols:
            block_residual = ca.substitute([block_residual], solved_symbols, solved_values)[0]
        jacobian = ca.jacobian(block_residual, block_unknowns)
        if ca.depends_on(jacobian, block_unknowns):
            raise BuildError(
                f"{flat.name}: nonlinear algebraic loop in {_describe(ca.vertsplit(block_unknowns))}: "
                "only blocks linear in their unknowns can be solved without a Newton solver"
            )
        offset = ca.substitute([block_residual], [block_unknowns], [ca.DM.zeros(block_unknowns.shape)])[0]
        solution = -offset / jacobian if len(cols) == 1 else _solve_linear_block(jacobian, offset)
        for k, c in enumerate(cols):
            solved_symbols.append(unknowns[c])
            solved_values.append(solution[k])

    value_of = dict(zip([s.name() for s in solved_symbols], solved_values))
    aliases = _alias_pairs(flat)
    renamed = {state: output for output, state in aliases.items()}
    states, derivatives = [], []
    for state, der in zip(flat.states, flat.derivatives):
        name = renamed.get(state.name, state.name)
        start = next((a.start for a in flat.algebraics if a.name == name), state.start)
        description = flat.descriptions.get(name, state.description)
        symbol = ca.MX.sym(name) if name != state.name else state.symbol
        states.append(FlatVariable(name, symbol, start, state.unit, description))
        derivatives.append(value_of[der.name()])
    # A state known by its top-level alias (body.v -> v) gets a symbol of that name.
    old_state_symbols = [s.symbol for s in flat.states]
    new_state_symbols = [s.symbol for s in states]
    solved_values = ca.substitute(solved_values, old_state_symbols, new_state_symbols)
    derivatives = ca.substitute(derivatives, old_state_symbols, new_state_symbols)
    value_of = dict(zip([s.name() for s in solved_symbols], solved_values))

    outputs, output_variables = {}, {}
    algebraic_by_name = {a.name: a for a in flat.algebraics}
    for name in flat.outputs:
        if name in aliases:
            continue  # the state itself is the output
        outputs[name] = value_of[name]
        output_variables[name] = algebraic_by_name[name]

    model = ExplicitModel(
        name=flat.name,
        states=states,
        state_derivatives=derivatives,
        inputs=flat.inputs,
        parameters=flat.parameters,
        outputs=outputs,
        output_variables=output_variables,
        experiment=flat.experiment,
    )
    dynamic = ca.vertcat(*[s.symbol for s in states], *[u.symbol for u in flat.inputs])
    indicators, seen = [], set()
    for candidate in switching_functions(flat.residuals):
        explicit = ca.substitute([candidate], solved_symbols, solved_values)[0]
        if ca.depends_on(explicit, dynamic) and str(explicit) not in seen:
            seen.add(str(explicit))
            indicators.append(explicit)
    model.event_indicators = indicators
    for name, message in flat.assertions.items():
        check = value_of[name]
        if ca.depends_on(check, dynamic):
            raise BuildError(f"{flat.name}: assert on {name.rsplit('.', 1)[0]} depends on states or inputs; "
                             "only parameter asserts are supported")
        model.checks.append(check)
        model.check_messages.append(message)
    return model


_SWITCHES = {ca.OP_LT, ca.OP_LE, ca.OP_FMIN, ca.OP_FMAX}


def switching_functions(expressions) -> list[ca.MX]:
    """Zero-crossing functions of every comparison, min, max and abs in ``expressions``.

    Given as event indicators, they make the integrator stop at each switch instead of
    stepping over it. Found on the flat equations, where each switch appears once.
    """
    found: dict[str, ca.MX] = {}
    seen_nodes: set[int] = set()
    stack = list(expressions)
    while stack:
        node = stack.pop()
        key = node.__hash__()
        if key in seen_nodes or node.is_symbolic() or node.is_constant():
            continue
        seen_nodes.add(key)
        candidate = None
        if node.n_dep() == 2 and node.op() in _SWITCHES:
            candidate = node.dep(0) - node.dep(1)
        elif node.n_dep() == 1 and node.op() == ca.OP_FABS:
            candidate = node.dep(0)
        if candidate is not None:
            found.setdefault(str(candidate), candidate)
        stack.extend(node.dep(i) for i in range(node.n_dep()))
    return list(found.values())
