"""Vectorised C for a run of identical blocks: one SIMD loop across the vehicles.

``Function.map(n)`` evaluates a block n times through CasADi's scalar virtual
machine, about 1 us per vehicle for the closed loop (it is trigonometry-
bound). :func:`batched` translates the block's SX instruction list into one
C loop over the vehicles, compiles it with the machine's C compiler
(``-O3 -march=native -ffast-math``, so glibc's vector math library evaluates
sin and cos several vehicles at a time) and loads it back as a CasADi
``external`` function with the same inputs and outputs as the map. Only the
simulation uses it: derivatives (linearization) keep the mapped form.

It falls back (returns None) when there is no compiler, the function holds a
call to another function (a QP solver, a Python callback), or an operation is
not translated; the caller then uses ``Function.map``.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

__all__ = ["batched", "available", "MIN_BATCH"]

MIN_BATCH = 32
"""Runs shorter than this stay ``Function.map`` (compiling would not pay off)."""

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
_CACHE: dict[tuple, ca.Function] = {}


def _compiler() -> str | None:
    return os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")


def available() -> bool:
    """Whether a C compiler is there to build vectorised runs."""
    return _compiler() is not None and os.environ.get("FORMATION_BLOCKS_SIMD", "1") != "0"


def _body(fcn: ca.Function) -> list[str] | None:
    """C statements for one vehicle ``j``, or None if an op is not translated."""
    lines = []
    sizes_in = [fcn.size1_in(i) for i in range(fcn.n_in())]
    sizes_out = [fcn.size1_out(i) for i in range(fcn.n_out())]
    for k in range(fcn.n_instructions()):
        op = fcn.instruction_id(k)
        ins, outs = fcn.instruction_input(k), fcn.instruction_output(k)
        if op == ca.OP_INPUT:
            i, nz = ins
            src = "in0[0]" if i == 0 else f"in{i}[{nz} + {sizes_in[i]}*j]"
            lines.append(f"w{outs[0]} = {src};")
        elif op == ca.OP_OUTPUT:
            o, nz = outs
            lines.append(f"out{o}[{nz} + {sizes_out[o]}*j] = w{ins[0]};")
        elif op == ca.OP_CONST:
            lines.append(f"w{outs[0]} = {float(fcn.instruction_constant(k))!r};")
        elif op in UNARY and len(ins) >= 1:
            lines.append(f"w{outs[0]} = " + UNARY[op].format(f"w{ins[0]}") + ";")
        elif op in BINARY and len(ins) >= 2:
            lines.append(f"w{outs[0]} = " + BINARY[op].format(f"w{ins[0]}", f"w{ins[1]}") + ";")
        else:
            return None
    return lines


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
    src += [
        f"EXPORT int {name}(const double** arg, double** res, casadi_int* iw, double* w, int mem) {{",
        f"  double* zero = w; double* sink = w + {zeros};",
        f"  memset(zero, 0, {zeros} * sizeof(double));",
    ]
    for i in range(n_in):
        src.append(f"  const double* restrict in{i} = arg[{i}] ? arg[{i}] : zero;")
    for o in range(n_out):
        src.append(f"  double* restrict out{o} = res[{o}] ? res[{o}] : sink;")
    src += [
        f"  for (casadi_int j = 0; j < {count}; ++j) {{",
        f"    double {decl};",
        *[f"    {line}" for line in body],
        "  }",
        "  return 0;",
        "}",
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
        f"  if (sz_w) *sz_w = {zeros + sink};",
        "  return 0;",
        "}",
    ]
    return "\n".join(src) + "\n"


def _cache_dir() -> Path:
    root = Path(os.environ.get("FORMATION_BLOCKS_CACHE", Path(tempfile.gettempdir())))
    path = root / f"formation_blocks_simd_{os.getuid() if hasattr(os, 'getuid') else 0}"
    path.mkdir(parents=True, exist_ok=True)
    return path


def batched(fcn: ca.Function, count: int) -> ca.Function | None:
    """``fcn.map(count)`` as vectorised compiled C, or None when that is not possible.

    The first input (``t``) is shared by all vehicles; every other input and
    output is a (rows x count) matrix, as for ``Function.map``. (A single
    swarm-wide block, such as the ideal links at n = 1000, is not compiled:
    gcc takes minutes over 50 000 lines of straight-line code.)
    """
    if count < MIN_BATCH or not available():
        return None
    key = (id(fcn), count)
    hit = _CACHE.get(key)
    if hit is not None and hit[0] is fcn:
        return hit[1]
    try:
        sx = fcn if fcn.is_a("SXFunction") else fcn.expand()
    except RuntimeError:
        return None
    if any(sx.sparsity_in(i).nnz() != sx.size1_in(i) * sx.size2_in(i) for i in range(sx.n_in())):
        return None
    if (
        sx.n_in() == 0
        or sx.size1_in(0) * sx.size2_in(0) != 1
        or any(sx.size2_in(i) != 1 for i in range(sx.n_in()))
    ):
        return None
    digest = hashlib.sha1(sx.serialize().encode() + str(count).encode()).hexdigest()[:16]
    name = f"fb_batch_{digest}"
    source = _source(sx, count, name)
    if source is None:
        return None
    folder = _cache_dir()
    lib = folder / f"{name}.so"
    if not lib.exists():
        c_file = folder / f"{name}.c"
        c_file.write_text(source)
        partial = folder / f"{name}.{os.getpid()}.so"
        cmd = [
            _compiler(), "-O3", "-march=native", "-ffast-math", "-fopenmp-simd", "-fPIC",
            "-shared", str(c_file), "-o", str(partial), "-lmvec", "-lm",
        ]  # fmt: skip
        done = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if done.returncode != 0:  # e.g. no libmvec: try without vector math
            cmd = [c for c in cmd if c not in ("-lmvec", "-fopenmp-simd")]
            done = subprocess.run(cmd, capture_output=True, text=True, check=False)
            if done.returncode != 0:
                return None
        os.replace(partial, lib)
    fun = ca.external(name, str(lib))
    _CACHE[key] = (fcn, fun)
    return fun
