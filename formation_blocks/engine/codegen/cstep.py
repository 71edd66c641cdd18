"""The integration step of a small model as compiled C, correction QP inside.

On the thesis run (n = 6, correction on) the engine's step is an SX function
whose correction QPs (four a step, one more for the outputs) are call nodes to
CasADi's DAQP plugin. CasADi's virtual machine and the plugin's per-call
bookkeeping then cost about twice the arithmetic. :func:`compiled_step` asks
CasADi to write the whole step as C (``CodeGenerator``: the RK4 stages, the
outputs, the ``if_else`` short-circuit and DAQP's own C interface), compiles
it with the machine's C compiler against the DAQP library CasADi ships
(``libdaqpstat.a``, headers in ``casadi/include``), and loads it back as a
CasADi ``external`` with the same inputs and outputs. The engine's call path
stays one CasADi Function; the parameter vector stays an input, so changing a
parameter value never recompiles.

The solver is still CasADi's DAQP interface, the same code path with the same
options, so the numbers are the interpreted step's bit for bit (IEEE flags,
:data:`formation_blocks.engine.codegen.simd.EXACT_FLAGS`; tests/test_cstep.py holds the
thesis run to bit equality). The library goes through the compile cache of
:mod:`formation_blocks.engine.codegen.simd`: private folder, a name that is the SHA-256 of
everything it depends on (here also the bytes of ``libdaqpstat.a``), a
SHA-256 record checked before loading, and a numeric check against the
interpreted step on load.

It falls back to the interpreted step (returns None) when:

* compiled C is switched off (``FORMATION_BLOCKS_SIMD=0`` or
  ``compile_model(..., simd=False)``): silently, that was asked for;
* there is no C compiler: with one INFO record per process on this module's
  logger and no warning (a normal set-up: the same results, only slower);
* the step calls something CasADi cannot write as C (another QP plugin, a
  Python callback, a vectorised kernel of :mod:`formation_blocks.engine.codegen.simd`), or
  is larger than :data:`MAX_INSTRUCTIONS`: silently (swarms have their own
  compiled kernels);
* the build or the load fails: with a warning from the cache.

The compiled step has no derivatives; nothing differentiates the engine's
integration step (linearization uses the model's own functions).
"""

from __future__ import annotations

import hashlib
import logging
import os
import tempfile
import warnings
from pathlib import Path

import casadi as ca
import numpy as np

from formation_blocks.engine.codegen import simd as _simd

__all__ = ["MAX_INSTRUCTIONS", "CompiledStepWarning", "compiled_step", "step_stats", "wanted"]

MAX_INSTRUCTIONS = 30000
"""Largest step (SX instructions or MX nodes, its own and those of every function it
calls) written as C: gcc takes about 2 s for the thesis step's 7200 at -O2, and
minutes for the MPC governor's 117 000 (its plan data alone is 110 000)."""

CODEGEN_CLASSES = frozenset(
    {"SXFunction", "MXFunction", "Switch", "DaqpInterface", "Map", "Mapaccum"}
)
"""Function classes a compiled step may contain: CasADi writes each of them as C
(``DaqpInterface``: the DAQP plugin, linked against the DAQP library CasADi ships)."""

_HINT = "fb_batch_STEP"
STATS = {"generated": 0, "loaded": 0, "fallbacks": 0}
"""Steps written as C, steps loaded from the cache (or built), steps left interpreted
because a compiler or a library was missing or failed (since import)."""
_WARNED: set[str] = set()
_LOG = logging.getLogger(__name__)


NO_COMPILER = (
    "formation-blocks: no C compiler, so long runs use the interpreted CasADi step "
    "(the same results; with gcc, or CC set, they run faster)"
)
"""The INFO record of a process without a C compiler (``logging``; silent by default)."""


class CompiledStepWarning(RuntimeWarning):
    """The step could not be compiled; the interpreted CasADi step runs (same numbers)."""


def step_stats() -> dict:
    """How many steps were written as C, loaded, or left interpreted since import.

    Returns
    -------
    dict
        ``generated``, ``loaded``, ``fallbacks`` counts (a copy).
    """
    return dict(STATS)


def wanted() -> bool:
    """Whether compiled steps are tried by default (POSIX, ``FORMATION_BLOCKS_SIMD`` not 0).

    Without a C compiler they are still tried, so that the fallback is reported.

    Returns
    -------
    bool
    """
    return os.name == "posix" and os.environ.get("FORMATION_BLOCKS_SIMD", "1") != "0"


def _casadi_dir() -> Path:
    return Path(ca.__file__).parent


def _daqp_link() -> tuple[tuple[str, ...], tuple[str, ...], str] | str:
    """(compile flags, link arguments, a line naming the library's SHA-256), or why not."""
    root = _casadi_dir()
    lib, header = root / "libdaqpstat.a", root / "include" / "daqp" / "api.h"
    if not lib.is_file() or not header.is_file():
        return f"this CasADi ships no DAQP library to link ({lib} or {header} is missing)"
    digest = hashlib.sha256(lib.read_bytes()).hexdigest()
    return (f"-I{root / 'include'}",), (str(lib),), f"/* links {lib.name} sha256 {digest} */"


def _warn_once(reason: str) -> None:
    STATS["fallbacks"] += 1
    if reason in _WARNED:
        return
    _WARNED.add(reason)
    warnings.warn(
        f"compiled step not used ({reason}); running the interpreted CasADi step instead "
        "(the same numbers, about twice the CPU time on the thesis run)",
        CompiledStepWarning,
        stacklevel=3,
    )


def _no_compiler() -> None:
    """No C compiler: one INFO record per process, not a warning (the numbers are the same)."""
    STATS["fallbacks"] += 1
    if NO_COMPILER in _WARNED:
        return
    _WARNED.add(NO_COMPILER)
    _LOG.info(NO_COMPILER)


def _size(fun: ca.Function) -> int:
    """Instructions (SX) or nodes (MX) of ``fun`` and of every function it calls."""

    def own(g: ca.Function) -> int:
        if g.is_a("SXFunction"):
            return g.n_instructions()
        return g.n_nodes() if g.is_a("MXFunction") else 0

    return own(fun) + sum(own(g) for g in fun.find_functions())


# CasADi's C for a conic fails the whole call when the solver reports no success, whatever
# ``error_on_fail``; the library's QPs are all built with error_on_fail=False, so the
# plugin returns its last iterate and the simulation goes on (the slack reports a
# violation). Without this the compiled step would raise where the interpreted one does not.
_FAIL_ON_QP = "  if (!d_qp.success) {\n    return -1;\n  }\n"


def _source(fun: ca.Function) -> str:
    """CasADi's C for ``fun`` under the exported name :data:`_HINT`."""
    args = fun.mx_in()
    named = ca.Function(_HINT, args, fun.call(args), fun.name_in(), fun.name_out())
    with tempfile.TemporaryDirectory(prefix="fb_cstep_") as tmp:
        gen = ca.CodeGenerator("fb_cstep.c", {"with_header": False})
        gen.add(named)
        gen.generate(tmp + os.sep)
        source = (Path(tmp) / "fb_cstep.c").read_text()
    return source.replace(_FAIL_ON_QP, "  /* error_on_fail = false: the last iterate */\n")


def _probe(fun: ca.Function, params) -> list[np.ndarray] | None:
    """The load check's point: inputs random in [-0.5, 0.5], the last (P) the model's values.

    Random parameters would give the QP negative weights, which no model has.
    """
    if params is None:
        return None
    rng = np.random.default_rng(20161)
    args = [rng.uniform(-0.5, 0.5, (fun.size1_in(i), fun.size2_in(i))) for i in range(fun.n_in())]
    args[-1] = np.asarray(params, dtype=float).reshape(args[-1].shape)
    return args


def compiled_step(fun: ca.Function, params=None, build: bool = True) -> ca.Function | None:
    """``fun`` as compiled C loaded as a CasADi external, or None (see the module notes).

    Parameters
    ----------
    fun : casadi.Function
        The step (or output interval) of a small model, correction QPs inside;
        its last input is the parameter vector.
    params : array_like, optional
        Parameter values at which the loaded library is checked against ``fun``
        (the model's defaults); None: random values.
    build : bool, optional
        False: only load a library built before on this machine (None if none).

    Returns
    -------
    casadi.Function or None
        The same inputs and outputs, the same numbers; None when it falls back.

    Raises
    ------
    UnsafeCacheError
        If the cache folder (:func:`formation_blocks.engine.codegen.simd.cache_dir`) could be
        written by someone else.
    """
    if not wanted():
        return None
    classes = {g.class_name() for g in fun.find_functions()}
    if not classes <= CODEGEN_CLASSES or _size(fun) > MAX_INSTRUCTIONS:
        return None
    if not _simd.available():
        _no_compiler()
        return None
    source = _source(fun)
    flags, libs = (), ()
    if "DaqpInterface" in classes:
        link = _daqp_link()
        if isinstance(link, str):
            _warn_once(link)
            return None
        flags, libs, stamp = link
        source = stamp + "\n" + source  # the library's bytes are part of the cache key
    STATS["generated"] += 1
    probe = _probe(fun, params)
    step = _simd.compiled(fun, source, _HINT, flags, libs, _warn_once, probe, build)
    if step is None:
        return None
    STATS["loaded"] += 1
    return step
