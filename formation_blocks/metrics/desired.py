"""The desired positions of (4.5) from a response, in one compiled map, and the
reference errors against them."""

from __future__ import annotations

import threading
from functools import lru_cache

import casadi as ca
import numpy as np

from formation_blocks.metrics.signals import _derived, signal, vehicle_count

# --------------------------------------------------------------------------- manoeuvre metrics
# J_total (5.14) measures how well the vehicles track the *controlled* reference
# xi_contr, so a controller that refuses the manoeuvre scores best. The metrics
# below measure the manoeuvre itself: how far xi_contr lags the commanded xi^r.


@lru_cache(maxsize=1)
def _desired_positions_function() -> ca.Function:
    """``(xi, r_rel) -> r^d``, (4.5), taken from the reference consensus block itself."""
    from formation_blocks.blocks.consensus import _consensus_functions

    output = _consensus_functions()[1]  # p = (kappa, r_rel); rd does not depend on kappa
    xi, r_rel = ca.SX.sym("xi", 6), ca.SX.sym("r_rel", 3)
    p = ca.vertcat(1.0, r_rel)
    rd = output(0.0, xi, ca.DM.zeros(12), p)[12:15]  # (4.5): r_c + W_R_R(delta) r_rel
    return ca.Function("desired_position", [xi, r_rel], [rd], ["xi", "r_rel"], ["rd"])


@lru_cache(maxsize=8)
def _desired_positions_map(columns: int) -> ca.Function:
    """(4.5) over ``columns`` samples at once (built once per size)."""
    return _desired_positions_function().map(columns)


DESIRED_BLOCK = 1024
"""Columns of one call of the compiled (4.5) kernel (:func:`_desired_positions_kernel`)."""
DESIRED_BUILD_CALLS = 8
"""Large evaluations of (4.5) in one process before its kernel is built (gcc, about
0.1 s idle); a kernel built before is loaded at once. A study builds it, a few runs do not."""
_DESIRED_CALLS = [0]


def _desired_positions_kernel(build: bool):
    """(4.5) over :data:`DESIRED_BLOCK` columns as compiled C: the kernel, or None.

    CasADi writes the block's own function, mapped, as C; it is built with the
    exact flags of :func:`formation_blocks.engine.codegen.simd.compiled` (IEEE arithmetic in
    the order written), so it gives the interpreter's numbers bit for bit
    (tested), several times faster: the interpreter's Map is most of a run's
    metrics (docs/benchmarks.md). None without a C compiler or with
    ``FORMATION_BLOCKS_SIMD=0``; ``build=False`` only loads a kernel built before.
    """
    if _KERNEL:
        return _KERNEL[0]
    from formation_blocks.engine.codegen import cstep as _cstep
    from formation_blocks.engine.codegen import simd as _simd

    if not (_cstep.wanted() and _simd.available()):
        _KERNEL.append(None)
        return None
    fun, source = _desired_positions_source()
    kernel = _simd.compiled(fun, source, _cstep._HINT, build=build)
    if kernel is None and not build:
        return None  # none built before: a later call may build it
    _KERNEL.append(kernel)
    return kernel


_KERNEL: list = []  # [None] or [function] once decided
_BUFFERS = threading.local()  # the kernel's buffer, one per thread (a buffer is not shareable)


def _kernel_buffer(kernel: ca.Function):
    """This thread's ``(buffer, evaluate)`` of the compiled (4.5) kernel."""
    held = getattr(_BUFFERS, "held", None)
    if held is None or held[0] is not kernel:
        held = _BUFFERS.held = (kernel, *kernel.buffer())
    return held[1:]


@lru_cache(maxsize=1)
def _desired_positions_source() -> tuple[ca.Function, str]:
    from formation_blocks.engine.codegen.cstep import _source

    fun = _desired_positions_map(DESIRED_BLOCK)
    return fun, _source(fun)


def _evaluate(buffer, evaluate, xi_in: np.ndarray, r_in: np.ndarray, rd: np.ndarray) -> None:
    buffer.set_arg(0, memoryview(xi_in))
    buffer.set_arg(1, memoryview(r_in))
    buffer.set_res(0, memoryview(rd))
    evaluate()
    if buffer.ret():
        raise RuntimeError("evaluating the desired positions (4.5) failed")


def _desired_positions(xi: np.ndarray, r_rel: np.ndarray) -> np.ndarray:
    """(4.5) at every sample: xi (6, N) and r_rel (3, N) -> r^d (3, N).

    The block's own function for all columns (vehicles and samples side by
    side) on numpy buffers, no conversion to CasADi matrices: in blocks of
    :data:`DESIRED_BLOCK` columns through the compiled kernel where there is
    one and the call is large, else in one interpreted evaluation.
    """
    columns = xi.shape[1]
    xi_in = np.ascontiguousarray(xi.T, dtype=float)  # (N, 6): the columns one after the other
    r_in = np.ascontiguousarray(r_rel.T, dtype=float)
    rd = np.empty((columns, 3))
    kernel = None
    if columns >= DESIRED_BLOCK:
        _DESIRED_CALLS[0] += 1
        kernel = _desired_positions_kernel(build=_DESIRED_CALLS[0] >= DESIRED_BUILD_CALLS)
    if kernel is None:
        _evaluate(*_desired_positions_map(columns).buffer(), xi_in, r_in, rd)
        return rd.T
    buffer = _kernel_buffer(kernel)
    full = columns - columns % DESIRED_BLOCK
    for a in range(0, full, DESIRED_BLOCK):
        b = a + DESIRED_BLOCK
        _evaluate(*buffer, xi_in[a:b], r_in[a:b], rd[a:b])
    if full < columns:  # the last columns, padded with zeros
        xi_pad, r_pad = np.zeros((DESIRED_BLOCK, 6)), np.zeros((DESIRED_BLOCK, 3))
        xi_pad[: columns - full], r_pad[: columns - full] = xi_in[full:], r_in[full:]
        out = np.empty((DESIRED_BLOCK, 3))
        _evaluate(*buffer, xi_pad, r_pad, out)
        rd[full:] = out[: columns - full]
    return rd.T


def formation_shape(response) -> np.ndarray:
    """The desired relative positions r_rel,i (n, 3), read back from a response.

    Inverts (4.5) at the first sample: r_rel,i = W_R_R(delta_i)' (r_i^d - r_c,i),
    so a response carries its own shape and the metrics need nothing else.

    Parameters
    ----------
    response : control.TimeResponseData
        A formation run (outputs of :func:`formation_blocks.formation_system`).

    Returns
    -------
    numpy.ndarray
        Shaped (n, 3) [m].
    """
    from formation_blocks.core.rotations import rotation_matrix

    n = vehicle_count(response)
    shape = np.zeros((n, 3))
    for i in range(1, n + 1):
        xi0 = signal(response, f"xi{i}", 6)[:, 0]
        rd0 = signal(response, f"rd{i}", 3)[:, 0]
        shape[i - 1] = rotation_matrix(xi0[3:6]).T @ (rd0 - xi0[0:3])
    return shape


def _reference_errors(response, shape, samples=slice(None)) -> np.ndarray:
    """|r^d_i(xi^r) - r^d_i(xi_contr)| per vehicle, (n, 3, N): the formation's lag.

    ``samples`` selects the output instants (all by default).
    """
    shape = formation_shape(response) if shape is None else np.asarray(shape, dtype=float)
    rd_r = _desired_over(response, "xi_r", shape)[..., samples]
    rd_c = _desired_over(response, "xi_c", shape)[..., samples]
    return np.ascontiguousarray(np.abs(rd_r - rd_c).transpose(1, 0, 2))


def _desired_over(response, name: str, shape: np.ndarray) -> np.ndarray:
    """r^d_i (4.5) of the frame signal ``name`` for every vehicle and sample, (3, n, N).

    Computed once per response, frame and shape (the lag, the final pose and J_cmd
    share it), keyed on the frame's values, so a response edited in place is
    computed again; read-only.
    """
    xi = signal(response, name, 6)

    def compute():
        n, N = len(shape), xi.shape[1]
        if n == 0:
            rd = np.zeros((3, 0, N))
        else:
            rd = _desired_positions(np.tile(xi, n), np.repeat(shape.T, N, axis=1))
            rd = rd.reshape(3, n, N)
        rd.setflags(write=False)
        return rd

    key = ("desired", name, shape.shape, shape.tobytes(), xi.shape, xi.tobytes())
    return _derived(response, key, compute)
