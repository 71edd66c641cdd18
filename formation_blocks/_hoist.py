"""Hoist what depends only on the parameters out of a compiled step.

With parameters as symbolic inputs, every evaluation of the RK4 step would
recompute expressions such as ``1 / m`` or ``m * g`` that are constant during
a run (with the values baked in, CasADi folded them when the function was
built). :func:`hoist` splits an SX function ``f(..., P, ...)`` into
``g(P) -> Q`` (those parameter-only expressions, evaluated once per run) and
``h(..., Q, ...)`` (the rest, taking ``Q`` in place of ``P``), by replaying
the function's instruction list with CasADi's own operators.
"""

from __future__ import annotations

import casadi as ca

__all__ = ["hoist"]


def hoist(fcn: ca.Function, p_index: int) -> tuple[ca.Function, ca.Function] | None:
    """``(g, h)`` with ``fcn(..., P, ...) == h(..., g(P), ...)``; None if not an SX function.

    ``h`` has the inputs of ``fcn`` with input ``p_index`` replaced by ``Q``;
    ``g`` maps ``P`` to ``Q``.
    """
    if not fcn.is_a("SXFunction"):
        return None
    n_in = fcn.n_in()
    syms = [ca.SX.sym(fcn.name_in(i), fcn.sparsity_in(i)) for i in range(n_in)]
    nz_in = [ca.vertsplit(ca.vec(s)) if s.numel() else [] for s in syms]
    outs = [[ca.SX(0)] * fcn.nnz_out(o) for o in range(fcn.n_out())]
    work: list = [None] * max(fcn.sz_w(), 1)
    # per work slot: 0 depends on other inputs, 1 only on P, 2 a constant
    kind = [0] * len(work)
    hoisted: dict[int, ca.SX] = {}  # id of a P-only expression -> its Q symbol
    q_exprs: list[ca.SX] = []
    q_syms: list[ca.SX] = []

    def use(slot: int, for_kind: int) -> ca.SX:
        value = work[slot]
        if kind[slot] == 1 and for_kind == 0:
            key = id(value)
            sym = hoisted.get(key)
            if sym is None:
                sym = ca.SX.sym(f"q{len(q_syms)}")
                hoisted[key] = sym
                q_exprs.append(value)
                q_syms.append(sym)
                work[slot] = value  # keep the object alive (its id is the key)
            return sym
        return value

    keep: list = []  # expressions referenced by id must not be collected
    for k in range(fcn.n_instructions()):
        op = fcn.instruction_id(k)
        ins, dst = fcn.instruction_input(k), fcn.instruction_output(k)
        if op == ca.OP_INPUT:
            i, nz = ins
            work[dst[0]] = nz_in[i][nz]
            kind[dst[0]] = 1 if i == p_index else 0
        elif op == ca.OP_OUTPUT:
            o, nz = dst
            outs[o][nz] = use(ins[0], 0)
        elif op == ca.OP_CONST:
            work[dst[0]] = ca.SX(fcn.instruction_constant(k))
            kind[dst[0]] = 2
        else:
            args = [a for a in ins if a >= 0]
            kinds = [kind[a] for a in args]
            new_kind = 0 if 0 in kinds else (1 if 1 in kinds else 2)
            vals = [use(a, new_kind) for a in args]
            if len(vals) == 1:
                value = ca.SX.unary(op, vals[0])
            elif len(vals) == 2:
                value = ca.SX.binary(op, vals[0], vals[1])
            else:
                return None
            keep.append(value)
            work[dst[0]] = value
            kind[dst[0]] = new_kind
    # P-only outputs are hoisted too (use(..., 0) above); rebuild h and g
    Q = ca.vertcat(*q_syms) if q_syms else ca.SX(0, 1)
    h_in = list(syms)
    h_in[p_index] = Q
    h_out = [
        ca.reshape(ca.vertcat(*col), fcn.size1_out(o), fcn.size2_out(o))
        if fcn.nnz_out(o) == fcn.numel_out(o)
        else None
        for o, col in enumerate(outs)
    ]
    if any(o is None for o in h_out):
        return None
    names_in = list(fcn.name_in())
    names_in[p_index] = "Q"
    h = ca.Function(fcn.name() + "_q", h_in, h_out, names_in, fcn.name_out())
    g = ca.Function(
        fcn.name() + "_derived",
        [syms[p_index]],
        [ca.vertcat(*q_exprs) if q_exprs else ca.SX(0, 1)],
        ["P"],
        ["Q"],
    )
    return g, h
