"""Reference consensus (Section 4.2) and maximum-distance consensus (Section 4.3).

Per-vehicle block ``reference_consensus`` (one per vehicle, continuous time)::

    states   xi[0..5]                  vehicle i's understanding of the reference frame (4.3)
    inputs   xi_nbr[0..5], dxi_nbr[0..5]
             the eta-weighted averages of what vehicle i hears: its neighbours'
             (xi_j, dxi_j) and, if linked, the virtual leader's (xi_c, dxi_c)
    outputs  xi[0..5], dxi[0..5]       state and its rate (4.4)
             rd[0..2]                  desired absolute position (4.5)
             p[0..2]                   desired offset from the frame origin in the world frame
                                       (ERRATA C5), the input of the max-distance consensus

With the weights w_ij = a_ij / eta_i and w_i,VL = b_i / eta_i (they sum to one),
(4.4) reads  dxi_i = dxi_nbr_i - kappa (xi_i - xi_nbr_i).  How ``xi_nbr`` and
``dxi_nbr`` are produced is the job of the *links*:

``ideal_links`` (joint, static)
    solves the algebraic loop of (4.4) exactly (ERRATA C4).
``link`` (one per sender, sampled, period T)
    samples the sender's (xi, dxi) every T seconds and delivers it one period
    later, held in between (zero-order hold). The receiving vehicle integrates
    (4.4) continuously against the held messages. Because both xi_j and dxi_j
    arrive with the same one-period delay, the per-mode recursion has spectral
    radius max|mu(D_eta^-1 A)| < 1 on every graph linked to the leader (tested);
    a hold of dxi_j alone next to a fresh xi_j, integrated by Euler, is not
    stable (ERRATA C4).

Maximum-distance consensus (4.6)-(4.8): ``ideal_max_distance`` (joint, static:
converged at once, as in the thesis) and ``max_distance_consensus`` (one per
vehicle, sampled: one hop per communication round).
"""

from __future__ import annotations

import dataclasses
import functools
from functools import lru_cache

import casadi as ca
import control as ct
import numpy as np
import scipy.sparse as sp

from formation_blocks.blocks.graph import CommunicationGraph
from formation_blocks.core.adapt import symbolic_block
from formation_blocks.core.block import (
    _with_empty_p,
    attach,
    casadi_nlsys,
    make_function,
    restamp,
)
from formation_blocks.core.compose import sparse_dm
from formation_blocks.core.rotations import rotation_matrix

__all__ = [
    "NetworkedLinks",
    "reference_consensus",
    "ideal_links",
    "link",
    "ideal_max_distance",
    "max_distance_consensus",
    "true_max_distance",
    "vector_signal",
]


def vector_signal(name: str, size: int) -> list[str]:
    """Signal names ``name[0]`` ... ``name[size-1]``.

    Parameters
    ----------
    name : str
        Vector signal name.
    size : int
        Number of elements.

    Returns
    -------
    list of str
    """
    return [f"{name}[{k}]" for k in range(size)]


class NetworkedLinks:
    """Parameters of sampled communication links.

    Parameters
    ----------
    sample_period : float
        Communication period T [s]; messages are sampled every T and arrive
        one period later (delay T), held in between. Default 0.01 s (100 Hz).
    """

    def __init__(self, sample_period: float = 0.01):
        if not (np.isfinite(sample_period) and sample_period > 0):
            raise ValueError(
                f"NetworkedLinks.sample_period = {sample_period!r}: must be a positive time in s"
            )
        self.sample_period = float(sample_period)

    @property
    def delay(self) -> float:
        """Transport delay of one message [s] (one sample period)."""
        return self.sample_period

    def as_dict(self) -> dict:
        return {"sample_period": self.sample_period, "delay": self.delay}

    def __repr__(self) -> str:
        return f"NetworkedLinks(sample_period={self.sample_period})"


# --------------------------------------------------------------------------
# reference consensus, per vehicle


@lru_cache(maxsize=1)
def _consensus_functions():
    """(t, x, u, p) functions, p = (kappa, r_rel,i): shared by every vehicle."""

    def rate(xi, u, kappa):
        xi_nbr, dxi_nbr = u[0:6], u[6:12]
        return dxi_nbr - kappa * (xi - xi_nbr)  # (4.4), weights a_ij / eta_i summing to one

    def outputs(t, x, u, p):
        kappa, r_rel = p[0], p[1:4]
        offset = ca.mtimes(rotation_matrix(x[3:6]), r_rel)  # W R_R(delta_i) r_rel,i
        rd = x[0:3] + offset  # (4.5)
        return ca.vertcat(x, rate(x, u, kappa), rd, offset)

    update = make_function(
        "reference_consensus_update", lambda t, x, u, p: rate(x, u, p[0]), 6, 12, nparams=4
    )
    output = make_function("reference_consensus_output", outputs, 6, 12, nparams=4)
    return update, output


def _check_kappa(kappa, name: str) -> float:
    if isinstance(kappa, bool) or not isinstance(kappa, int | float | np.floating | np.integer):
        raise TypeError(f"{name}: kappa must be a number, got {type(kappa).__name__} {kappa!r}")
    if not (np.isfinite(kappa) and kappa > 0):
        raise ValueError(f"{name}: kappa = {kappa!r} must be positive")
    return float(kappa)


def reference_consensus(
    r_rel, kappa: float = 100.0, name: str = "consensus", r_rel_name: str = "r_rel"
) -> ct.NonlinearIOSystem:
    """Reference consensus module of one vehicle, (4.4)-(4.5).

    Parameters
    ----------
    r_rel : array_like, shape (3,)
        The vehicle's desired position in the reference frame [m].
    kappa : float
        Consensus gain kappa > 0 [1/s] (Section 5.3: 100).
    name : str
        System name.
    r_rel_name : str
        Name of the python-control parameter holding r_rel,i. python-control
        pushes one flat params dict to every block, so each vehicle needs its
        own name: :func:`formation_blocks.formation_diagram` uses ``r_rel_<i>``.

    Returns
    -------
    control.NonlinearIOSystem
        States ``xi[0..5]``; inputs ``xi_nbr[0..5]``, ``dxi_nbr[0..5]``;
        outputs ``xi``, ``dxi``, ``rd[0..2]`` (4.5), ``p[0..2]`` (ERRATA C5);
        params ``kappa`` and ``r_rel_name`` (a 3-vector).
    """
    try:
        r_rel = np.asarray(r_rel, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise TypeError(f"{name}: r_rel must be 3 numbers, got {r_rel!r}") from None
    if r_rel.shape != (3,) or not np.all(np.isfinite(r_rel)):
        raise ValueError(f"{name}: r_rel must be 3 finite numbers, got {r_rel!r}")
    kappa = _check_kappa(kappa, name)
    return restamp(_consensus_prototype(), name, {"kappa": kappa, r_rel_name: r_rel})


@functools.cache
def _consensus_prototype() -> ct.NonlinearIOSystem:
    """One consensus block; every vehicle's is stamped from it (:func:`restamp`)."""
    update, output = _consensus_functions()
    xi = vector_signal("xi", 6)
    return casadi_nlsys(
        update,
        output,
        params={"kappa": 100.0, "r_rel": np.zeros(3)},
        inputs=vector_signal("xi_nbr", 6) + vector_signal("dxi_nbr", 6),
        outputs=xi + vector_signal("dxi", 6) + vector_signal("rd", 3) + vector_signal("p", 3),
        states=xi,
        name="consensus",
    )


# --------------------------------------------------------------------------
# ideal links: the algebraic loop of (4.4) solved exactly


def ideal_links(
    graph: CommunicationGraph, kappa: float = 100.0, name: str = "links"
) -> ct.NonlinearIOSystem:
    """Instantaneous links: (4.4) solved jointly for all vehicles (ERRATA C4).

    Stacking (4.4) gives M dxi = -kappa M xi + b (dxi_c + kappa xi_c) with
    M = diag(eta) - A. Because M 1 = b and M is invertible on a graph linked to
    the leader, the unique solution is dxi_i = dxi_c - kappa (xi_i - xi_c) for
    every vehicle. The block returns each vehicle's weighted averages
    ``xi_nbr_i = (A xi + b xi_c)_i / eta_i`` and ``dxi_nbr_i = (A dxi + b dxi_c)_i / eta_i``
    evaluated at that solution.

    Parameters
    ----------
    graph : CommunicationGraph
        Follower graph and VL links; must reach every vehicle from the VL.
    kappa : float, optional
        Consensus gain of (4.4) [1/s] (thesis: 100).
    name : str, optional
        Block name.

    Returns
    -------
    control.NonlinearIOSystem
        Static; inputs ``xi{i}[0..5]`` for i = 1..n then ``xi_c[0..5]``,
        ``dxi_c[0..5]``; outputs ``xi_nbr{i}[0..5]``, ``dxi_nbr{i}[0..5]``.
    """
    if not isinstance(graph, CommunicationGraph):
        raise TypeError(f"graph must be a CommunicationGraph, got {type(graph).__name__}")
    kappa = _check_kappa(kappa, name)
    n = graph.n
    W = sp.csr_matrix(sp.diags(1.0 / graph.eta) @ graph.sparse_adjacency)  # w_ij = a_ij / eta_i
    w_vl = graph.vl_links / graph.eta
    W.sort_indices()
    fcn, kernel = _links_function(W, w_vl)
    inputs = [s for i in range(1, n + 1) for s in vector_signal(f"xi{i}", 6)]
    inputs += vector_signal("xi_c", 6) + vector_signal("dxi_c", 6)
    outputs = [s for i in range(1, n + 1) for s in vector_signal(f"xi_nbr{i}", 6)]
    outputs += [s for i in range(1, n + 1) for s in vector_signal(f"dxi_nbr{i}", 6)]
    # reorder: the law stacks xi_nbr of all vehicles, then dxi_nbr of all vehicles
    sys = casadi_nlsys(
        None, fcn, inputs=inputs, outputs=outputs, name=name, params={"kappa": kappa}
    )
    if kernel is not None:
        attach(sys, dataclasses.replace(symbolic_block(sys), kernel=kernel))
    return sys


_LINKS: dict = {}
"""The links' function and kernel per graph (at most 16 kept)."""


def _links_function(W: sp.csr_matrix, w_vl: np.ndarray):
    """The links' CasADi function (and kernel) for one graph, built once per graph: equal
    graphs give the very same function, so models built from them are one structure."""
    n = W.shape[0]
    key = (n, W.indptr.tobytes(), W.indices.tobytes(), W.data.tobytes(), w_vl.tobytes())
    hit = _LINKS.get(key)
    if hit is None:
        hit = _LINKS[key] = _build_links(n, W, w_vl)
        while len(_LINKS) > 16:
            _LINKS.pop(next(iter(_LINKS)))
    return hit


def _build_links(n: int, W: sp.csr_matrix, w_vl: np.ndarray):
    Wdm, wdm = sparse_dm(W), ca.DM(w_vl)

    def law(t, x, u, p):
        kappa = p[0]
        xi = ca.reshape(u[: 6 * n], 6, n).T  # n x 6
        xi_c, dxi_c = u[6 * n : 6 * n + 6].T, u[6 * n + 6 : 6 * n + 12].T
        ones = ca.DM.ones(n, 1)
        dxi = ca.mtimes(ones, dxi_c) - kappa * (xi - ca.mtimes(ones, xi_c))  # solution of (4.4)
        xi_nbr = ca.mtimes(Wdm, xi) + ca.mtimes(wdm, xi_c)
        dxi_nbr = ca.mtimes(Wdm, dxi) + ca.mtimes(wdm, dxi_c)
        return ca.vertcat(ca.reshape(xi_nbr.T, -1, 1), ca.reshape(dxi_nbr.T, -1, 1))

    fcn = make_function("ideal_links", law, 0, 6 * n + 12, nparams=1)
    kernel = _LinksKernel(fcn, W, w_vl) if n >= LINKS_KERNEL_MIN else None
    return fcn, kernel


class _LinksKernel:
    """``kernel(order)`` of the ideal links (see :attr:`SymbolicBlock.kernel`); the compiled
    kernels are built on first use, and left out when the block is pickled or copied."""

    def __init__(self, output_p: ca.Function, W, w_vl):
        self._args = (output_p, W, w_vl)
        self._made: dict = {}

    def __getstate__(self):
        return {"_args": self._args, "_made": {}}

    def _kernel(self, interleaved: bool):
        if interleaved not in self._made:
            self._made[interleaved] = _links_kernel(*self._args, interleaved)
        return self._made[interleaved]

    def __call__(self, order=None):
        """The kernel; with ``order``, one whose output j is the block's output order[j]."""
        n = self._args[1].shape[0]
        if order is None or np.array_equal(order, np.arange(12 * n)):
            return self._kernel(False)
        if np.array_equal(order, _interleaved(n)):  # as the consensus blocks read them
            return self._kernel(True)
        return None


def _interleaved(n: int) -> np.ndarray:
    """The links' outputs vehicle by vehicle: xi_nbr_i[0..5], then dxi_nbr_i[0..5]."""
    own = np.arange(6 * n).reshape(n, 6)
    return np.hstack([own, own + 6 * n]).reshape(-1)


LINKS_KERNEL_MIN = 32
"""Swarms from this size on evaluate the ideal links with the compiled CSR kernel
(:func:`_links_kernel`) when the engine runs its SIMD path."""


def _links_kernel(
    sx: ca.Function, W: sp.csr_matrix, w_vl: np.ndarray, interleaved: bool = False
) -> ca.Function | None:
    """The ideal links' law as a CSR loop in C: O(nnz) work, not an expanded instruction list.

    The same arithmetic as ``law`` in :func:`ideal_links`, in the same order
    (each row's products summed in ascending neighbour order, then the
    leader's term), compiled without fast-math or fused multiply-adds, so it
    gives the interpreted function's numbers bit for bit (tested). The graph
    (W in CSR, w_VL) is data in the source; kappa stays a parameter. A row's
    neighbours are read once for all six components (six independent sums,
    each in the same order as before).

    ``interleaved``: the outputs vehicle by vehicle (:func:`_interleaved`), the
    order in which the consensus blocks read them, so the swarm's glue passes
    them on without a 12 n gather per evaluation.
    """
    from formation_blocks.engine.codegen import simd as _simd

    n = W.shape[0]
    W = sp.csr_matrix(W)
    W.sum_duplicates()
    W.sort_indices()

    def table(ctype, name, values, fmt):
        return (
            f"static const {ctype} {name}[{max(len(values), 1)}] = {{"
            + (",".join(fmt(v) for v in values) or "0")
            + "};"
        )

    hint = "fb_batch_NAME"
    body = [
        table("casadi_int", "indptr", W.indptr.tolist(), str),
        table("casadi_int", "indices", W.indices.tolist(), str),
        table("double", "wij", W.data.tolist(), repr),
        table("double", "wvl", [float(v) for v in w_vl], repr),
        "const double* u = arg[2];",
        f"if (!u) {{ memset(w, 0, {6 * n + 12} * sizeof(double)); u = w; }}",
        "double* y = res[0];",
        "if (!y) return 0;",
        "const double kappa = arg[3] ? arg[3][0] : 0.0;",
        f"const double* xc = u + {6 * n};",
        f"const double* dxc = u + {6 * n + 6};",
        f"double* dxi = w + {6 * n + 12};",
        f"for (casadi_int j = 0; j < {n}; ++j)  /* the solution of (4.4), ERRATA C4 */",
        "  for (int k = 0; k < 6; ++k)",
        "    dxi[6*j + k] = dxc[k] - kappa * (u[6*j + k] - xc[k]);",
        f"for (casadi_int i = 0; i < {n}; ++i) {{",
        "  double a[6] = {0.0, 0.0, 0.0, 0.0, 0.0, 0.0}, d[6] = {0.0, 0.0, 0.0, 0.0, 0.0, 0.0};",
        "  for (casadi_int q = indptr[i]; q < indptr[i + 1]; ++q) {",
        "    const double wq = wij[q];",
        "    const double* uj = u + 6*indices[q];",
        "    const double* dj = dxi + 6*indices[q];",
        "    for (int k = 0; k < 6; ++k) { a[k] += wq * uj[k]; d[k] += wq * dj[k]; }",
        "  }",
        "  if (wvl[i] != 0.0)",
        "    for (int k = 0; k < 6; ++k) { a[k] += wvl[i] * xc[k]; d[k] += wvl[i] * dxc[k]; }",
        "  for (int k = 0; k < 6; ++k) {",
        (
            "    y[12*i + k] = a[k]; y[12*i + 6 + k] = d[k];"
            if interleaved
            else f"    y[6*i + k] = a[k]; y[{6 * n} + 6*i + k] = d[k];"
        ),
        "  }",
        "}",
    ]
    if interleaved:  # checked on load against the interpreted law in the same order
        args = sx.mx_in()
        sx = ca.Function(f"{sx.name()}_interleaved", args, [sx.call(args)[0][_interleaved(n)]])
    source = _simd.external_source(
        hint, [(1, 1), (0, 1), (6 * n + 12, 1), (1, 1)], [(12 * n, 1)], 12 * n + 12, body
    )
    return _simd.compiled(sx, source, hint)


# --------------------------------------------------------------------------
# sampled links


@lru_cache(maxsize=64)
def _link_functions(size: int):
    update = make_function("link_update", lambda t, x, u: u, size, size)  # sample and send
    output = make_function("link_output", lambda t, x, u: x, size, size)  # delivered, held
    return update, output


def link(
    links: NetworkedLinks, signals: tuple[str, ...] = ("xi", "dxi"), name: str = "link"
) -> ct.NonlinearIOSystem:
    """A sampled broadcast link: what the sender had at t_k arrives at t_(k+1).

    Parameters
    ----------
    links : NetworkedLinks
        Sample period.
    signals : tuple of str
        Names of the 6-vectors carried, e.g. ``("xi", "dxi")``.
    name : str
        System name.

    Returns
    -------
    control.NonlinearIOSystem
        Discrete-time (``dt = links.sample_period``); inputs ``<sig>[k]``,
        states and outputs ``<sig>_rx[k]`` (the held message).
    """
    names_in = [s for sig in signals for s in vector_signal(sig, 6)]
    names_out = [s for sig in signals for s in vector_signal(f"{sig}_rx", 6)]
    update, output = _link_functions(len(names_in))
    return casadi_nlsys(
        update,
        output,
        inputs=names_in,
        outputs=names_out,
        states=names_out,
        name=name,
        dt=links.sample_period,
    )


# --------------------------------------------------------------------------
# maximum-distance consensus


def true_max_distance(offsets) -> np.ndarray:
    """zeta^r of (4.6): the true [max_i p_i; min_i p_i] of the vehicles' offsets.

    Parameters
    ----------
    offsets : array_like
        World-frame offsets p_i [m], shaped (n, 3), or (n, 3, N) over time.

    Returns
    -------
    numpy.ndarray
        Shaped (6,), or (6, N): the componentwise maximum, then minimum.
    """
    p = np.asarray(offsets, dtype=float)
    return np.concatenate([p.max(axis=0), p.min(axis=0)], axis=0)


def ideal_max_distance(n: int, name: str = "max_distance") -> ct.NonlinearIOSystem:
    """Maximum-distance consensus converged at once (Section 5.4): zeta_i = zeta^r.

    Parameters
    ----------
    n : int
        Number of vehicles.
    name : str, optional
        Block name.

    Returns
    -------
    control.NonlinearIOSystem
        Static; inputs ``p{i}[0..2]`` (each vehicle's world-frame offset,
        ERRATA C5); outputs ``zeta[0..5]`` = [max_i p_i; min_i p_i] (4.6).
    """

    inputs = [s for i in range(1, n + 1) for s in vector_signal(f"p{i}", 3)]
    fcn, kernel = _max_distance_function(n)
    sys = casadi_nlsys(None, fcn, inputs=inputs, outputs=vector_signal("zeta", 6), name=name)
    if kernel is not None:
        attach(sys, dataclasses.replace(symbolic_block(sys), kernel=kernel))
    return sys


@lru_cache(maxsize=16)
def _max_distance_function(n: int):
    """The block's CasADi function (and kernel), built once per n."""

    def law(t, x, u):
        p = ca.reshape(u, 3, n)
        return ca.vertcat(ca.mmax(p[0, :]), ca.mmax(p[1, :]), ca.mmax(p[2, :]),
                          ca.mmin(p[0, :]), ca.mmin(p[1, :]), ca.mmin(p[2, :]))  # fmt: skip

    fcn = make_function("ideal_max_distance", law, 0, 3 * n)
    kernel = _MaxKernel(_with_empty_p(fcn), n) if n >= LINKS_KERNEL_MIN else None
    return fcn, kernel


class _MaxKernel:
    """``kernel(order)`` of the maximum-distance block (outputs in its order only)."""

    def __init__(self, output_p: ca.Function, n: int):
        self._args = (output_p, n)
        self._made: list = []

    def __getstate__(self):
        return {"_args": self._args, "_made": []}

    def __call__(self, order=None):
        """The kernel (outputs in the block's order only)."""
        if order is not None and not np.array_equal(order, np.arange(6)):
            return None
        if not self._made:
            self._made.append(_max_distance_kernel(*self._args))
        return self._made[0]


def _max_distance_kernel(sx: ca.Function, n: int) -> ca.Function | None:
    """zeta^r of (4.6) as a C loop over the vehicles, not 6 (n - 1) SX instructions.

    ``ca.mmax`` and ``ca.mmin`` of a row are the chains fmax(...fmax(p_1, p_2)..., p_n);
    the loop takes the same chain in the same order, each step written out as CasADi
    evaluates it: fmax(a, v) is v if v > a or a is NaN, else a (a tie, such as -0 and
    +0, keeps a; the C library's fmax returns +0 for fmax(-0, +0) here, so it is not
    called). It gives the interpreted function's numbers bit for bit (tested, signed
    zeros and NaN included), at a fraction of the SX form's cost in a large swarm's
    right-hand side.
    """
    from formation_blocks.engine.codegen import simd as _simd

    hint = "fb_batch_NAME"
    body = [
        "const double* u = arg[2];",
        "double* y = res[0];",
        "if (!y) return 0;",
        f"if (!u) {{ memset(w, 0, {3 * n} * sizeof(double)); u = w; }}",
        "double hx = u[0], hy = u[1], hz = u[2], lx = u[0], ly = u[1], lz = u[2];",
        "/* CasADi's fmax(h, v): v if v > h (a maxsd, no branch on the data) or h is NaN */",
        "#define FB_MAX(h, v) do { const double m_ = (v) > (h) ? (v) : (h); "
        "(h) = (h) != (h) ? (v) : m_; } while (0)",
        "#define FB_MIN(l, v) do { const double m_ = (v) < (l) ? (v) : (l); "
        "(l) = (l) != (l) ? (v) : m_; } while (0)",
        f"for (casadi_int j = 1; j < {n}; ++j) {{  /* (4.6): six chains side by side */",
        "  const double vx = u[3*j], vy = u[3*j + 1], vz = u[3*j + 2];",
        "  FB_MAX(hx, vx); FB_MAX(hy, vy); FB_MAX(hz, vz);",
        "  FB_MIN(lx, vx); FB_MIN(ly, vy); FB_MIN(lz, vz);",
        "}",
        "y[0] = hx; y[1] = hy; y[2] = hz; y[3] = lx; y[4] = ly; y[5] = lz;",
    ]
    source = _simd.external_source(
        hint, [(1, 1), (0, 1), (3 * n, 1), (0, 1)], [(6, 1)], 3 * n, body
    )
    return _simd.compiled(sx, source, hint)


@lru_cache(maxsize=256)
def _max_distance_functions(degree: int, hops: int):
    """Hop-indexed synchronous max/min broadcast (4.8).

    State m (6 x hops): column h-1 holds M^h, the max/min of the offsets within
    h hops. A vehicle broadcasts [own; M^1 .. M^(hops-1)] and a round sets
    M_i^h <- combine(M_i^(h-1), M_j^(h-1) for neighbours j): one hop per round.
    zeta_i combines everything known, so for a fixed formation it equals (4.8)
    initialised with zeta_i = [p_i; p_i] (ERRATA C5) and reaches zeta^r within
    diameter rounds; a value is forgotten after ``hops`` rounds, so the estimate
    follows a turning formation whose maxima shrink.
    """
    size = 6 * hops

    def combine(stack):  # 6 x k: max of the maxima, min of the minima
        return ca.vertcat(*[ca.mmax(stack[r, :]) for r in range(3)],
                          *[ca.mmin(stack[r, :]) for r in range(3, 6)])  # fmt: skip

    def message(x, u):
        p = u[0:3]
        return ca.horzcat(ca.vertcat(p, p), ca.reshape(x, 6, hops)[:, : hops - 1])

    def update(t, x, u):
        own = message(x, u)
        nbr = [ca.reshape(u[3 + size * j : 3 + size * (j + 1)], 6, hops) for j in range(degree)]
        cols = [combine(ca.horzcat(own[:, h], *[nb[:, h] for nb in nbr])) for h in range(hops)]
        return ca.vertcat(*cols)

    def output(t, x, u):
        p = u[0:3]
        zeta = combine(ca.horzcat(ca.vertcat(p, p), ca.reshape(x, 6, hops)))
        return ca.vertcat(zeta, ca.reshape(message(x, u), -1, 1))

    upd = make_function("max_distance_update", update, size, 3 + size * degree)
    out = make_function("max_distance_output", output, size, 3 + size * degree)
    return upd, out


def max_distance_consensus(
    degree: int, hops: int, links: NetworkedLinks, name: str = "max_distance"
) -> ct.NonlinearIOSystem:
    """Sampled maximum-distance consensus of one vehicle, (4.8): one hop per round.

    Parameters
    ----------
    degree : int
        Number of neighbours of the vehicle.
    hops : int
        How many rounds a value is remembered (at least the graph diameter).
    links : NetworkedLinks
        Communication period (one round per sample).
    name : str
        System name.

    Returns
    -------
    control.NonlinearIOSystem
        Discrete-time; inputs ``p[0..2]`` (own offset, ERRATA C5) then the
        neighbours' messages ``m{j}[k]`` (j = 0..degree-1, k < 6*hops);
        states ``m[k]`` (M^1 .. M^hops); outputs ``zeta[0..5]`` then
        ``msg[k]`` (the message it broadcasts, 6*hops values).
    """
    if hops < 1:
        raise ValueError(f"{name}: hops = {hops} must be at least 1")
    upd, out = _max_distance_functions(int(degree), int(hops))
    size = 6 * hops
    inputs = vector_signal("p", 3) + [
        s for j in range(degree) for s in vector_signal(f"m{j}", size)
    ]
    state = vector_signal("m", size)
    return casadi_nlsys(
        upd,
        out,
        inputs=inputs,
        outputs=vector_signal("zeta", 6) + vector_signal("msg", size),
        states=state,
        name=name,
        dt=links.sample_period,
    )
