"""Delay margin of the networked reference consensus (4.4), from the exact lifted map.

Between rounds each vehicle integrates (4.4), dxi_i = W dxi_rx - kappa (xi_i - W xi_rx),
against held messages (W = D_eta^-1 A); a message sent at round k is held from
round k+1+d on (``d`` extra rounds of delay, :class:`~formation_blocks.network.model.NetworkModel`).
Over one period T, with a = exp(-kappa T) and the message P[k-1-d] = (xi, dxi) held::

    xi[k+1] = a xi[k] + (1 - a) W xi_rx + (1 - a)/kappa W dxi_rx      (exact, (4.4) linear)
    P[k]    = (xi[k], -kappa xi[k] + kappa W xi_rx + W dxi_rx)         (what is sent at t_k)

so z[k] = (xi[k], P[k-1], ..., P[k-1-d]) obeys z[k+1] = F_d z[k]: the augmented
lifted system of dimension n (1 + 2 (d + 1)). The consensus error (the leader's
messages are exogenous) is stable iff rho(F_d) < 1. W is similar to a symmetric
matrix, so F_d splits into one block of size 1 + 2 (d + 1) per eigenvalue mu of W
(:func:`modal_radius`; :func:`lifted_map` is the full matrix).

What the map says (and the tests check against the full matrix and against the
compiled simulation): per mode, with L = z^-(1+d), the sent rate obeys
(1 - mu L) (dxi_sent + kappa xi) = 0, so the characteristic polynomial is
z^(..) (z - a) (z^(1+d) - mu) and

    rho(F_d) = max(exp(-kappa T), max|mu(W)|^(1/(1+d)))          (:func:`radius_formula`)

Because a graph linked to the leader has max|mu(W)| < 1, the networked
consensus is stable for *every* constant delay: there is no finite delay
margin. What a delay costs is speed: the slowest mode decays with the time
constant tau = (1+d) T / -ln max|mu(W)| (:func:`time_constant`), 15.4 times the
latency on the thesis tree. :func:`delay_margin` therefore reports the largest
delay for which the map is stable (None: every delay up to ``max_delay``) and,
given a required time constant, the largest delay that meets it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import eigsh

from formation_blocks.blocks.graph import CommunicationGraph

__all__ = [
    "consensus_network",
    "lifted_map",
    "modal_radius",
    "spectral_radius",
    "radius_formula",
    "time_constant",
    "delay_margin",
    "DelayMargin",
]


_DENSE_MODES = 500
"""Up to this many vehicles the modes of W come from a dense eigensolver; above, from
ARPACK on the sparse matrix (only the largest |mu| is needed there)."""


def _weights(graph: CommunicationGraph) -> sp.csr_matrix:
    """W = D_eta^-1 A, sparse (4.4)."""
    return sp.csr_matrix(sp.diags(1.0 / graph.eta) @ graph.sparse_adjacency)


def _symmetric(graph: CommunicationGraph) -> sp.csr_matrix:
    """D_eta^-1/2 A D_eta^-1/2: similar to W and symmetric, so its eigenvalues are W's."""
    s = sp.diags(1.0 / np.sqrt(graph.eta))
    return sp.csr_matrix(s @ graph.sparse_adjacency @ s)


def lifted_map(graph: CommunicationGraph, period: float, delay: int, kappa: float = 100.0):
    """F_d, the exact one-round map of z = (xi, P[k-1], ..., P[k-1-d]) (module docstring).

    Parameters
    ----------
    graph : CommunicationGraph
        Follower graph and VL links (W = D_eta^-1 A).
    period : float
        Round T [s].
    delay : int
        Extra rounds d >= 0 beyond the one every sampled link has.
    kappa : float
        Consensus gain of (4.4) [1/s].

    Returns
    -------
    numpy.ndarray
        Square matrix of size n (1 + 2 (d + 1)).
    """
    if delay < 0 or int(delay) != delay:
        raise ValueError(f"delay = {delay!r}: whole extra rounds >= 0")
    return _lifted(_weights(graph).toarray(), period, int(delay), kappa)  # F_d is dense


def _lifted(W, period, d, kappa):
    n = W.shape[0]
    a = np.exp(-kappa * period)
    slots = d + 1
    N = n * (1 + 2 * slots)
    F = np.zeros((N, N))
    I = np.eye(n)
    old = 1 + 2 * d  # block index of the oldest slot's xi (P[k-1-d]); its dxi follows
    xi_rx = slice(n * old, n * (old + 1))
    dxi_rx = slice(n * (old + 1), n * (old + 2))
    F[0:n, 0:n] = a * I
    F[0:n, xi_rx] = (1 - a) * W
    F[0:n, dxi_rx] = (1 - a) / kappa * W
    F[n : 2 * n, 0:n] = I  # P[k] xi part
    F[2 * n : 3 * n, 0:n] = -kappa * I  # P[k] dxi part
    F[2 * n : 3 * n, xi_rx] = kappa * W
    F[2 * n : 3 * n, dxi_rx] = W
    for s in range(1, slots):  # shift P[k-s] <- P[k-s] of the previous state's slot s-1
        dst = slice(n * (1 + 2 * s), n * (3 + 2 * s))
        src = slice(n * (1 + 2 * (s - 1)), n * (3 + 2 * (s - 1)))
        F[dst, src] = np.eye(2 * n)
    return F


def spectral_radius(graph, period: float, delay: int, kappa: float = 100.0) -> float:
    """rho(F_d) from the full lifted matrix.

    Parameters
    ----------
    graph : CommunicationGraph
        The graph.
    period : float
        Round T [s].
    delay : int
        Extra rounds d.
    kappa : float
        Consensus gain [1/s].

    Returns
    -------
    float
        Largest eigenvalue modulus of :func:`lifted_map`.
    """
    return float(max(abs(np.linalg.eigvals(lifted_map(graph, period, delay, kappa)))))


def _modes(graph: CommunicationGraph) -> np.ndarray:
    # W = D^-1 A is similar to D^-1/2 A D^-1/2 (symmetric): real eigenvalues
    return np.linalg.eigvalsh(_symmetric(graph).toarray())


def _largest_mode(graph: CommunicationGraph) -> float:
    """max |mu(W)|: dense for small graphs, ARPACK on the sparse matrix for a swarm."""
    if graph.n <= _DENSE_MODES:
        return float(np.max(np.abs(_modes(graph))))
    S = _symmetric(graph)
    if S.nnz == 0:
        return 0.0
    return float(abs(eigsh(S, k=1, which="LM", return_eigenvectors=False)[0]))


def modal_radius(graph, period: float, delay: int, kappa: float = 100.0) -> float:
    """rho(F_d) as the largest over the modes mu of W of the scalar blocks (fast).

    Parameters
    ----------
    graph : CommunicationGraph
        The graph.
    period : float
        Round T [s].
    delay : int
        Extra rounds d.
    kappa : float
        Consensus gain [1/s].

    Returns
    -------
    float
        rho(F_d), equal to :func:`spectral_radius` (W is diagonalisable).
    """
    rho = 0.0
    for mu in np.unique(np.round(_modes(graph), 12)):
        block = _lifted(np.array([[mu]]), period, int(delay), kappa)
        rho = max(rho, float(max(abs(np.linalg.eigvals(block)))))
    return rho


def radius_formula(graph, period: float, delay: int, kappa: float = 100.0) -> float:
    """max(exp(-kappa T), max|mu(W)|^(1/(1+d))): rho(F_d) in closed form (module docstring).

    Parameters
    ----------
    graph : CommunicationGraph
        The graph.
    period : float
        Round T [s].
    delay : int
        Extra rounds d.
    kappa : float
        Consensus gain [1/s].

    Returns
    -------
    float
        The closed-form spectral radius.
    """
    mu = _largest_mode(graph)
    return max(float(np.exp(-kappa * period)), mu ** (1.0 / (1 + int(delay))))


def time_constant(graph, period: float, delay: int, kappa: float = 100.0) -> float:
    """Time constant [s] of the slowest consensus mode, -T / ln rho(F_d).

    Parameters
    ----------
    graph : CommunicationGraph
        The graph.
    period : float
        Round T [s].
    delay : int
        Extra rounds d.
    kappa : float
        Consensus gain [1/s].

    Returns
    -------
    float
        Seconds (inf when unstable).
    """
    rho = modal_radius(graph, period, delay, kappa)
    return float("inf") if rho >= 1 else -period / float(np.log(rho))


@dataclass(frozen=True)
class DelayMargin:
    """The result of :func:`delay_margin`.

    Attributes
    ----------
    rounds : int or None
        Largest extra delay d (rounds) such that every d' <= d is stable;
        -1 if even d = 0 is unstable, None if every d up to ``max_delay`` is.
    seconds : float or None
        The total latency (1 + rounds) T it allows [s].
    radius : list of float
        rho(F_d) for d = 0 .. the first unstable d (or ``max_delay``).
    time_constant : list of float
        -T / ln rho(F_d) [s] for the same d.
    rounds_for_time_constant : int or None
        Largest d whose time constant is at most the required one (-1: not
        even d = 0; None when no requirement was given).
    period : float
        Round T [s] of the analysis.
    kappa : float
        Consensus gain [1/s] of the analysis.
    """

    rounds: int | None
    seconds: float | None
    radius: list
    time_constant: list
    rounds_for_time_constant: int | None
    period: float
    kappa: float


def delay_margin(
    graph: CommunicationGraph,
    period: float = 0.01,
    kappa: float = 100.0,
    max_delay: int = 30,
    required_time_constant: float | None = None,
) -> DelayMargin:
    """Largest constant extra delay for which the networked reference consensus is stable.

    Scans d = 0 .. ``max_delay`` with the exact lifted map (per mode; the
    eigenvalue problems grow with d, so beyond some 30 rounds use
    :func:`radius_formula`, which the tests check against the map).

    Parameters
    ----------
    graph : CommunicationGraph
        The graph.
    period : float
        Round T [s].
    kappa : float
        Consensus gain [1/s].
    max_delay : int
        Largest extra delay scanned [rounds].
    required_time_constant : float, optional
        Report also the largest delay whose slowest mode is at least this fast [s].

    Returns
    -------
    DelayMargin

    Examples
    --------
    >>> import formation_blocks as fb
    >>> from formation_blocks.network.delay_margin import delay_margin
    >>> m = delay_margin(fb.THESIS_TREE, max_delay=10, required_time_constant=0.5)
    >>> m.rounds is None, m.rounds_for_time_constant  # stable for every delay; tau <= 0.5 s
    (True, 2)
    """
    if not (np.isfinite(period) and period > 0):
        raise ValueError(f"period = {period!r} must be a positive time in s")
    if not (np.isfinite(kappa) and kappa > 0):
        raise ValueError(f"kappa = {kappa!r} must be positive")
    radius, taus = [], []
    rounds = None
    for d in range(int(max_delay) + 1):
        radius.append(modal_radius(graph, period, d, kappa))
        taus.append(float("inf") if radius[-1] >= 1 else -period / float(np.log(radius[-1])))
        if radius[-1] >= 1.0:
            rounds = d - 1
            break
    seconds = (1 + rounds) * period if rounds is not None and rounds >= 0 else None
    meets = None
    if required_time_constant is not None:
        ok = [d for d, tau in enumerate(taus) if tau <= required_time_constant]
        meets = -1
        for d in range(len(taus)):  # the largest d with every d' <= d meeting it
            if d in ok:
                meets = d
            else:
                break
    return DelayMargin(rounds, seconds, radius, taus, meets, float(period), float(kappa))


def consensus_network(graph: CommunicationGraph, network, kappa: float = 100.0):
    """Only the reference consensus over modelled links (no vehicles), as a Diagram.

    The compiled check of :func:`delay_margin`.

    Parameters
    ----------
    graph : CommunicationGraph
        The graph.
    network : NetworkModel
        The links.
    kappa : float
        Consensus gain [1/s].

    Returns
    -------
    Diagram
        External inputs ``xi_c[0..5]``, ``dxi_c[0..5]`` (the leader's
        messages); outputs ``xi{i}[0..5]``.
    """
    from formation_blocks.blocks.consensus import reference_consensus, vector_signal
    from formation_blocks.core.diagram import Diagram
    from formation_blocks.network.model import neighbour_mixer, network_link

    blocks, conn, ignore = [], [], []
    stream = 0
    for i in range(1, graph.n + 1):
        blocks.append(reference_consensus(np.zeros(3), kappa, name=f"consensus{i}"))
        sources = [(j, float(graph.sparse_adjacency[i - 1, j - 1])) for j in graph.neighbors(i)]
        if graph.vl_links[i - 1] > 0:
            sources.append((0, graph.vl_links[i - 1]))
        blocks.append(neighbour_mixer([w for _, w in sources], name=f"mixer{i}"))
        ignore += [f"mixer{i}.heard"] + [f"consensus{i}.{s}" for s in
                                          vector_signal("rd", 3) + vector_signal("p", 3)]  # fmt: skip
        for k in range(6):
            conn.append([f"mixer{i}.xi[{k}]", f"consensus{i}.xi[{k}]"])
            conn.append([f"consensus{i}.xi_nbr[{k}]", f"mixer{i}.xi_nbr[{k}]"])
            conn.append([f"consensus{i}.dxi_nbr[{k}]", f"mixer{i}.dxi_nbr[{k}]"])
        for s, (j, _) in enumerate(sources):
            name = f"link{j}_{i}"
            blocks.append(network_link(network, network.settings(j, i), stream, name=name))
            stream += 1
            ignore.append(f"{name}.age")
            for k in range(6):
                for sig in ("xi", "dxi"):
                    src = f"consensus{j}.{sig}[{k}]" if j else None
                    if src:
                        conn.append([f"{name}.{sig}[{k}]", src])
                    conn.append([f"mixer{i}.{sig}_rx{s}[{k}]", f"{name}.{sig}_rx[{k}]"])
            conn.append([f"mixer{i}.valid{s}", f"{name}.valid"])
    leader = [f"link0_{i}" for i in graph.leaders]
    inplist = [[f"{b}.xi[{k}]" for b in leader] for k in range(6)]
    inplist += [[f"{b}.dxi[{k}]" for b in leader] for k in range(6)]
    outlist = [f"consensus{i}.xi[{k}]" for i in range(1, graph.n + 1) for k in range(6)]
    ignore += [f"consensus{i}.dxi[{k}]" for i in range(1, graph.n + 1) for k in range(6)
               if not graph.neighbors(i)]  # fmt: skip
    return Diagram(
        blocks=blocks,
        connections=conn,
        inplist=inplist,
        inputs=vector_signal("xi_c", 6) + vector_signal("dxi_c", 6),
        outlist=outlist,
        outputs=[f"xi{i}[{k}]" for i in range(1, graph.n + 1) for k in range(6)],
        ignore_outputs=ignore,
        name="consensus_network",
    )
