"""C source for a run of identical blocks: a CasADi SX function as one SIMD loop.

:func:`_source` translates a block's SX instruction list into one C loop over the
vehicles, in tiles of :data:`TILE` (structure-of-arrays inside a tile), with the
``external`` interface CasADi loads (:func:`external_source`). Returns None for an
operation it does not translate, so the caller falls back to ``Function.map``.
"""

from __future__ import annotations

import casadi as ca

__all__ = ["external_source"]

_UNARY = {
    "OP_ASSIGN": "{0}",
    "OP_NEG": "(-{0})",
    "OP_EXP": "exp({0})",
    "OP_LOG": "log({0})",
    "OP_SQRT": "sqrt({0})",
    "OP_SQ": "({0}*{0})",
    "OP_TWICE": "(2.0*{0})",
    "OP_SIN": "sin({0})",
    "OP_COS": "cos({0})",
    "OP_TAN": "tan({0})",
    "OP_ASIN": "asin({0})",
    "OP_ACOS": "acos({0})",
    "OP_ATAN": "atan({0})",
    "OP_SINH": "sinh({0})",
    "OP_COSH": "cosh({0})",
    "OP_TANH": "tanh({0})",
    "OP_FABS": "fabs({0})",
    "OP_FLOOR": "floor({0})",
    "OP_CEIL": "ceil({0})",
    "OP_NOT": "((double)(!({0})))",
    "OP_SIGN": "((double)(({0})>0) - (double)(({0})<0))",
    "OP_INV": "(1.0/{0})",
    "OP_ERF": "erf({0})",
}
_BINARY = {
    "OP_ADD": "({0}+{1})",
    "OP_SUB": "({0}-{1})",
    "OP_MUL": "({0}*{1})",
    "OP_DIV": "({0}/{1})",
    "OP_POW": "pow({0},{1})",
    "OP_CONSTPOW": "pow({0},{1})",
    "OP_LT": "((double)({0}<{1}))",
    "OP_LE": "((double)({0}<={1}))",
    "OP_EQ": "((double)({0}=={1}))",
    "OP_NE": "((double)({0}!={1}))",
    "OP_AND": "((double)({0}&&{1}))",
    "OP_OR": "((double)({0}||{1}))",
    "OP_FMIN": "fmin({0},{1})",
    "OP_FMAX": "fmax({0},{1})",
    "OP_IF_ELSE_ZERO": "(({0})?({1}):0.0)",
    "OP_ATAN2": "atan2({0},{1})",
    "OP_FMOD": "fmod({0},{1})",
    "OP_COPYSIGN": "copysign({0},{1})",
    "OP_HYPOT": "hypot({0},{1})",
}


def _table(names: dict) -> dict[int, str]:
    return {getattr(ca, k): v for k, v in names.items() if hasattr(ca, k)}


UNARY, BINARY = _table(_UNARY), _table(_BINARY)


TILE = 32
"""Vehicles per tile: the kernel copies a tile's inputs into structure-of-arrays
buffers (one row of TILE values per signal), runs the vector loop over them, and
copies the outputs back into CasADi's interleaved (vehicle-major) layout."""

_HALF_PI = 1.5707963267948966


def _body(fcn: ca.Function) -> list[str] | None:
    """C statements for vehicle ``jj`` of a tile, or None if an op is not translated.

    Two things keep gcc from vectorising the loop, both checked on the compiled
    object: interleaved loads and stores (stride = the block's signal
    count; read from the tile's SoA buffers instead), and ``sin(x)``, ``cos(x)`` of
    one value, which gcc fuses into ``sincos``, a call without a vector variant
    that leaves the whole loop scalar. So ``cos(x)`` is written ``sin(x + pi/2)``
    (equal to rounding; the kernels run with -ffast-math anyway).
    """
    lines = []
    for k in range(fcn.n_instructions()):
        op = fcn.instruction_id(k)
        ins, outs = fcn.instruction_input(k), fcn.instruction_output(k)
        if op == ca.OP_INPUT:
            i, nz = ins
            src = "in0[0]" if i == 0 else f"tin{i}[{nz * TILE} + jj]"
            lines.append(f"w{outs[0]} = {src};")
        elif op == ca.OP_OUTPUT:
            o, nz = outs
            lines.append(f"tout{o}[{nz * TILE} + jj] = w{ins[0]};")
        elif op == ca.OP_CONST:
            lines.append(f"w{outs[0]} = {float(fcn.instruction_constant(k))!r};")
        elif op == ca.OP_COS:
            lines.append(f"w{outs[0]} = sin(w{ins[0]} + {_HALF_PI!r});")
        elif op in UNARY and len(ins) >= 1:
            lines.append(f"w{outs[0]} = " + UNARY[op].format(f"w{ins[0]}") + ";")
        elif op in BINARY and len(ins) >= 2:
            lines.append(f"w{outs[0]} = " + BINARY[op].format(f"w{ins[0]}", f"w{ins[1]}") + ";")
        else:
            return None
    return lines


def _preamble(sp_in, sp_out) -> list[str]:
    """Includes and the dense (rows, cols) sparsity patterns of a CasADi external."""
    src = [
        "#include <math.h>",
        "#include <string.h>",
        "typedef long long int casadi_int;",
        '#define EXPORT __attribute__ ((visibility ("default")))',
    ]
    for k, (r, c) in enumerate(sp_in):
        src.append(f"static const casadi_int sp_in{k}[3] = {{{r}, {c}, 1}};")
    for k, (r, c) in enumerate(sp_out):
        src.append(f"static const casadi_int sp_out{k}[3] = {{{r}, {c}, 1}};")
    return src


def _interface(name: str, n_in: int, n_out: int, sz_w: int) -> list[str]:
    """The entry points CasADi's ``external`` looks up beside the kernel ``name``."""
    return [
        f"EXPORT casadi_int {name}_n_in(void) {{ return {n_in}; }}",
        f"EXPORT casadi_int {name}_n_out(void) {{ return {n_out}; }}",
        f"EXPORT const casadi_int* {name}_sparsity_in(casadi_int i) {{",
        "  switch (i) {",
        *[f"    case {k}: return sp_in{k};" for k in range(n_in)],
        "    default: return 0;",
        "  }",
        "}",
        f"EXPORT const casadi_int* {name}_sparsity_out(casadi_int i) {{",
        "  switch (i) {",
        *[f"    case {k}: return sp_out{k};" for k in range(n_out)],
        "    default: return 0;",
        "  }",
        "}",
        f"EXPORT int {name}_work(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw,"
        " casadi_int* sz_w) {",
        f"  if (sz_arg) *sz_arg = {n_in};",
        f"  if (sz_res) *sz_res = {n_out};",
        "  if (sz_iw) *sz_iw = 0;",
        f"  if (sz_w) *sz_w = {sz_w};",
        "  return 0;",
        "}",
    ]


def external_source(name: str, sp_in, sp_out, sz_w: int, body: list[str]) -> str:
    """C source of a CasADi external ``name`` around ``body`` (the kernel's statements).

    ``body`` sees ``arg``, ``res`` (CasADi's pointers, possibly NULL) and a
    work vector ``w`` of ``sz_w`` doubles; ``sp_in``/``sp_out`` are the dense
    shapes of the inputs and outputs.
    """
    src = _preamble(sp_in, sp_out)
    src.append(
        f"EXPORT int {name}(const double** arg, double** res, casadi_int* iw, double* w, int mem) {{"
    )
    src += [f"  {line}" for line in body]
    src += ["  return 0;", "}"]
    src += _interface(name, len(sp_in), len(sp_out), sz_w)
    return "\n".join(src) + "\n"


def _source(fcn: ca.Function, count: int, name: str) -> str | None:
    body = _body(fcn)
    if body is None:
        return None
    n_in, n_out = fcn.n_in(), fcn.n_out()
    rows_in = [fcn.size1_in(i) for i in range(n_in)]
    rows_out = [fcn.size1_out(i) for i in range(n_out)]
    zeros = max([rows_in[i] * count for i in range(1, n_in)] + [1])
    sink = max([r * count for r in rows_out] + [1])
    sp_in = [(1, 1) if i == 0 else (rows_in[i], count) for i in range(n_in)]
    sp_out = [(r, count) for r in rows_out]
    decl = ", ".join(f"w{k}" for k in range(max(fcn.sz_w(), 1)))
    src = _preamble(sp_in, sp_out)
    src += [
        f"EXPORT int {name}(const double** arg, double** res, casadi_int* iw, double* w, int mem) {{",
        f"  double* zero = w; double* sink = w + {zeros};",
    ]
    # the zero input is needed only for an absent argument: clearing it on every call
    # was 3 % of a warm n = 3000 run (a parameter block is 20 values per vehicle)
    absent = " || ".join(f"!arg[{i}]" for i in range(n_in)) or "0"
    src.append(f"  if ({absent}) memset(zero, 0, {zeros} * sizeof(double));")
    for i in range(n_in):
        src.append(f"  const double* restrict in{i} = arg[{i}] ? arg[{i}] : zero;")
    for o in range(n_out):
        src.append(f"  double* restrict out{o} = res[{o}] ? res[{o}] : sink;")
    T = TILE
    src += [f"  double tin{i}[{rows_in[i] * T}];" for i in range(1, n_in)]
    src += [f"  double tout{o}[{max(rows_out[o], 1) * T}];" for o in range(n_out)]
    src += [
        f"  for (casadi_int jb = 0; jb < {count}; jb += {T}) {{",
        f"    const casadi_int m = {count} - jb < {T} ? {count} - jb : {T};",
    ]
    for i in range(1, n_in):  # gather the tile into rows (zeros past the last vehicle)
        src += [
            f"    for (casadi_int jj = 0; jj < {T}; ++jj)",
            f"      for (casadi_int r = 0; r < {rows_in[i]}; ++r)",
            f"        tin{i}[r*{T} + jj] = jj < m ? in{i}[r + {rows_in[i]}*(jb + jj)] : 0.0;",
        ]
    src += [
        "    #pragma omp simd",
        f"    for (casadi_int jj = 0; jj < {T}; ++jj) {{",
        f"      double {decl};",
        *[f"      {line}" for line in body],
        "    }",
    ]
    for o in range(n_out):  # scatter the tile back, vehicle-major
        src += [
            "    for (casadi_int jj = 0; jj < m; ++jj)",
            f"      for (casadi_int r = 0; r < {rows_out[o]}; ++r)",
            f"        out{o}[r + {rows_out[o]}*(jb + jj)] = tout{o}[r*{T} + jj];",
        ]
    src += [
        "  }",
        "  return 0;",
        "}",
    ]
    src += _interface(name, n_in, n_out, zeros + sink)
    return "\n".join(src) + "\n"
