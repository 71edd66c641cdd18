"""The QP floor: the thesis run's own step, correction QP inside, as C in a C loop.

The engine's compiled step (:mod:`formation_blocks.engine.codegen.cstep`) is CasADi's C
of one output interval: the RK4 stages, the outputs and the correction QPs through DAQP's
C library. :func:`build` writes that same C (``CodeGenerator``, DAQP linked from
CasADi's ``libdaqpstat.a``) with a ``main`` that chains every output interval of a run
in one loop and times it with ``CLOCK_PROCESS_CPUTIME_ID``: what the run's arithmetic and
its QPs cost with nothing around them (no Python, no CasADi runtime, no NumPy). It is
built with the compiled step's own flags (:data:`FLAGS`: IEEE arithmetic in the order
written), so its trajectory equals ``fb.simulate``'s to the last bit, which
:func:`run` reports. The hand-written floors of :mod:`formation_blocks.analysis.cfloor`
have no QP; this one is the floor of a run with the correction on.

Typical use::

    built = build(tmpdir, diagram)          # needs a C compiler and CasADi's DAQP
    result = run(built, diagram, timepts)   # best CPU of the repeats, states, outputs
"""

from __future__ import annotations

import os
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["FLAGS", "QPFloorUnavailable", "QPFloorResult", "build", "run"]

FLAGS = ("-O2", "-fno-fast-math", "-ffp-contract=off")
"""The compiled step's flags (``simd.EXACT_FLAGS`` without the shared-library ones)."""

_MAIN = r"""
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

static double cpu_now(void) {
  struct timespec ts;
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

int main(int argc, char** argv) {
  if (argc != 3) { fprintf(stderr, "usage: qp_floor IN OUT\n"); return 2; }
  FILE* in = fopen(argv[1], "rb");
  if (!in) { perror(argv[1]); return 2; }
  long long head[5]; /* nx, ny, nu, np, intervals, repeats */
  long long repeats;
  if (fread(head, sizeof head, 1, in) != 1 || fread(&repeats, sizeof repeats, 1, in) != 1)
    return 3;
  long long nx = head[0], ny = head[1], nu = head[2], np = head[3], nint = head[4];
  double* t = malloc(sizeof(double) * (nint + 1));
  double* x0 = malloc(sizeof(double) * nx);
  double* P = malloc(sizeof(double) * np);
  double* U = calloc((nint + 1) * (nu ? nu : 1), sizeof(double));
  if (fread(t, sizeof(double), nint + 1, in) != (size_t)(nint + 1)) return 3;
  if (fread(x0, sizeof(double), nx, in) != (size_t)nx) return 3;
  if (fread(P, sizeof(double), np, in) != (size_t)np) return 3;
  if (nu && fread(U, sizeof(double), (nint + 1) * nu, in) != (size_t)((nint + 1) * nu)) return 3;
  fclose(in);
  double* X = malloc(sizeof(double) * nx * (nint + 1));
  double* Y = malloc(sizeof(double) * ny * nint);
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  fb_batch_STEP_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  const casadi_real** arg = malloc(sizeof(casadi_real*) * (sz_arg > 5 ? sz_arg : 5));
  casadi_real** res = malloc(sizeof(casadi_real*) * (sz_res > 2 ? sz_res : 2));
  casadi_int* iw = malloc(sizeof(casadi_int) * (sz_iw ? sz_iw : 1));
  casadi_real* w = malloc(sizeof(casadi_real) * (sz_w ? sz_w : 1));
  fb_batch_STEP_incref();
  int mem = fb_batch_STEP_checkout();
  double best = 1e300;
  for (long long r = 0; r < repeats; ++r) {
    double start = cpu_now();
    for (long long i = 0; i < nx; ++i) X[i] = x0[i];
    for (long long k = 0; k < nint; ++k) { /* one output interval: x(t_k) -> x(t_k+1), y(t_k) */
      arg[0] = X + k * nx;
      arg[1] = t + k;
      arg[2] = U + k * nu;
      arg[3] = U + (k + 1) * nu;
      arg[4] = P;
      res[0] = X + (k + 1) * nx;
      res[1] = Y + k * ny;
      if (fb_batch_STEP(arg, res, iw, w, mem)) { fprintf(stderr, "step %lld failed\n", k); return 4; }
    }
    double took = cpu_now() - start;
    if (took < best) best = took;
  }
  fb_batch_STEP_release(mem);
  fb_batch_STEP_decref();
  FILE* out = fopen(argv[2], "wb");
  if (!out) { perror(argv[2]); return 2; }
  fwrite(&best, sizeof best, 1, out);
  fwrite(X, sizeof(double), nx * (nint + 1), out);
  fwrite(Y, sizeof(double), ny * nint, out);
  fclose(out);
  return 0;
}
"""


class QPFloorUnavailable(RuntimeError):
    """No C compiler, no DAQP library in CasADi, or a step CasADi cannot write as C."""


@dataclass
class QPFloorResult:
    """One run of the QP floor: its best CPU time and its trajectory."""

    cpu_s: float
    """Best CPU time of the repeats [s], the chained intervals alone."""
    states: np.ndarray
    """(nstates, len(timepts)), the engine's state order."""
    outputs: np.ndarray
    """(noutputs, len(timepts) - 1): the outputs at every instant but the last."""


def _interval(diagram, timepts, dt=None):
    """The model and the engine's own output-interval function for ``timepts``."""
    from formation_blocks.engine.model import compile_model

    model = compile_model(diagram, simd=False)  # the CasADi function, not its library
    _, grid = model._time_grid(timepts, dt, "rk4", integrate=False)
    if grid.fun is None:
        raise QPFloorUnavailable("the QP floor needs evenly spaced output times")
    return model, grid.fun


def build(workdir, diagram, timepts, dt=None) -> dict:
    """Write and compile the QP floor of ``diagram``'s output interval into ``workdir``.

    Parameters
    ----------
    workdir : path-like
        Where the source and the executable go.
    diagram : Diagram or control.InputOutputSystem
        The model (the thesis run with correction, in the bench).
    timepts : array_like
        Evenly spaced output times: the interval is the engine's for them.
    dt : float, optional
        The integration step (the engine's default when None).

    Returns
    -------
    dict
        ``exe``, ``compiler``, ``flags``.

    Raises
    ------
    QPFloorUnavailable
        Without a C compiler or CasADi's DAQP library, or when the build fails.
    """
    from formation_blocks.engine.codegen import cstep

    from . import cfloor

    cc = cfloor.compiler()
    if cc is None:
        raise QPFloorUnavailable("no C compiler ($CC, cc, gcc or clang)")
    _, fun = _interval(diagram, np.asarray(timepts, dtype=float), dt)
    classes = {g.class_name() for g in fun.find_functions()}
    if not classes <= cstep.CODEGEN_CLASSES:
        raise QPFloorUnavailable(f"the step calls {sorted(classes - cstep.CODEGEN_CLASSES)}")
    link = cstep._daqp_link()
    if isinstance(link, str):
        raise QPFloorUnavailable(link)
    includes, libs, _stamp = link
    work = Path(workdir)
    work.mkdir(parents=True, exist_ok=True)
    source = work / "qp_floor.c"
    source.write_text(cstep._source(fun) + _MAIN)
    exe = work / "qp_floor"
    cmd = [*cc, *FLAGS, *includes, str(source), "-o", str(exe), *libs, "-lm"]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False, timeout=600)
    if done.returncode != 0:
        raise QPFloorUnavailable(f"{' '.join(cmd[:2])} failed: {done.stderr.strip()[-400:]}")
    return {"exe": str(exe), "compiler": cc[0], "flags": " ".join(FLAGS)}


def run(built: dict, diagram, timepts, initial_state=None, repeats: int = 5, dt=None):
    """Run the QP floor on ``diagram`` from ``initial_state`` over ``timepts``.

    Parameters
    ----------
    built : dict
        From :func:`build` (on a model of the same structure).
    diagram : Diagram or control.InputOutputSystem
        The model; its parameter vector is the run's.
    timepts : array_like
        The output times the floor was built for (the same spacing).
    initial_state : array_like, optional
        The start; ``diagram.info["initial_state"]`` by default.
    repeats : int
        Runs in the process; the best CPU time counts.
    dt : float, optional
        The integration step (as for :func:`build`).

    Returns
    -------
    QPFloorResult
    """
    timepts = np.asarray(timepts, dtype=float)
    model, _ = _interval(diagram, timepts, dt)
    x0 = np.asarray(
        diagram.info["initial_state"] if initial_state is None else initial_state, dtype=float
    )
    P = model.param_vector()
    nint = timepts.size - 1
    nx, ny, nu = model.nstates, model.noutputs, model.ninputs
    work = Path(built["exe"]).parent
    src, dst = work / f"in_{os.getpid()}.bin", work / f"out_{os.getpid()}.bin"
    with open(src, "wb") as fh:
        np.array([nx, ny, nu, model.nparams, nint, repeats], dtype=np.int64).tofile(fh)
        timepts.tofile(fh)
        x0.tofile(fh)
        P.tofile(fh)
        if nu:
            np.zeros((nint + 1, nu)).tofile(fh)
    done = subprocess.run([built["exe"], str(src), str(dst)], capture_output=True, text=True,
                          check=False, timeout=600)  # fmt: skip
    if done.returncode != 0:
        raise QPFloorUnavailable(f"the QP floor failed: {done.stderr.strip()[-400:]}")
    data = np.fromfile(dst, dtype=float)
    src.unlink(missing_ok=True)
    dst.unlink(missing_ok=True)
    X = data[1 : 1 + nx * (nint + 1)].reshape(nint + 1, nx).T
    Y = data[1 + nx * (nint + 1) :].reshape(nint, ny).T
    return QPFloorResult(float(data[0]), X, Y)
