"""Communication links as python-control blocks: delay, jitter, loss, outages.

The thesis assumes a network "free of delays, without data losses" (Chapter 6);
``consensus.link`` models the mildest real network, one sample period of
latency. This module models worse ones, as ordinary sampled python-control
blocks that the engine compiles (TrueTime-style co-simulation, but inside the
diagram).

One :func:`network_link` per *directed* edge j -> i (and one per virtual-leader
link VL -> i) carries a packet: the sender's ``xi``, ``dxi`` and, between
vehicles, its maximum-distance message ``msg``. Per round k (t_k = k T)::

    packet P_k = u(t_k) is sent (unless the link is in an outage, or the round
    is not one of the link's own: ``send_every``), lost with a Bernoulli(p) or
    Gilbert-Elliott probability, else it arrives delta_k extra rounds later,
    delta_k = delay, or uniform on {lo..hi} per packet (jitter; packets may
    overtake each other).

    view(k)  = the freshest packet arrived by round k (a receiver never goes
               back to an older one); held when nothing new arrives.
    age(k)   = k - (round in which view(k) was sent)  [rounds]

Signals of the block (``m`` = packet size)::

    inputs   xi[0..5], dxi[0..5], (msg[0..m-13])          what the sender has now
    states   buf (D packets in flight), buf_eta (their arrival offsets), held[m],
             age, received, rng[0..1], ge                 (all sampled, period T)
    outputs  xi_rx, dxi_rx   view(k-1) during [t_k, t_k+1): what a continuous
                             receiver integrates against (as ``consensus.link``)
             msg_now         view(k) read at round k by the sampled max-distance
                             consensus (zero latency beyond the round, as the
                             broadcast of ``consensus.max_distance_consensus``);
                             the neutral message when stale
             age             rounds since view(k-1) was sent (BIG: never received)

With ``delay = 0``, ``loss = 0`` and no outage this is exactly
``consensus.link`` (tested on the whole formation).

Randomness is deterministic for a seed and lives inside the compiled code: each
link carries L'Ecuyer's combined multiplicative generator (1988; moduli
2147483563 and 2147483399) as two states. Its products stay below 2^47, so
double arithmetic is exact and :func:`packet_schedule` reproduces, in numpy,
the very draws the compiled block makes.

Per-link periods: a link with ``send_every = k`` samples its sender every k-th
base round (period k T) and holds in between; latency stays (1 + delay) base
rounds. Every block then runs at the one base period T, so the engine needs no
second rate.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import lru_cache

import casadi as ca
import control as ct
import numpy as np

from formation_blocks.blocks.consensus import vector_signal
from formation_blocks.core.block import casadi_nlsys, make_function
from formation_blocks.core.params import ParameterError

__all__ = [
    "GilbertElliott",
    "LinkSettings",
    "NetworkModel",
    "network_link",
    "neighbour_mixer",
    "packet_schedule",
    "consensus_lag",
    "NEVER",
]

NEVER = 1.0e9
"""Age (rounds) of a link that has never delivered anything; also 'no end' for outages."""
NEUTRAL = 1.0e6
"""|value| of the neutral max-distance message: -NEUTRAL for maxima, +NEUTRAL for minima."""

_M1, _A1 = 2147483563.0, 40014.0  # L'Ecuyer (1988), generator 1
_M2, _A2 = 2147483399.0, 40692.0  # generator 2
_OUTAGE_SLOTS = 4
"""Outage intervals per link block come in groups of this many parameter slots."""


@dataclass(frozen=True)
class GilbertElliott:
    """Two-state Markov (bursty) packet loss.

    Parameters
    ----------
    p_gb : float
        Probability per round of going from the good to the bad state.
    p_bg : float
        Probability per round of going back to the good state (mean burst
        length 1 / p_bg rounds).
    loss_good, loss_bad : float
        Loss probability in each state (Gilbert's model: 0 and 1).
    """

    p_gb: float
    p_bg: float
    loss_good: float = 0.0
    loss_bad: float = 1.0

    def __post_init__(self):
        for key in ("p_gb", "p_bg", "loss_good", "loss_bad"):
            value = getattr(self, key)
            if not (isinstance(value, int | float) and 0.0 <= value <= 1.0):
                raise ParameterError("GilbertElliott", key, value, "must be a probability")
        if self.p_gb + self.p_bg == 0:
            raise ParameterError("GilbertElliott", "p_bg", 0, "p_gb and p_bg cannot both be 0")

    @property
    def mean_loss(self) -> float:
        """Stationary loss rate."""
        bad = self.p_gb / (self.p_gb + self.p_bg)
        return (1 - bad) * self.loss_good + bad * self.loss_bad


def _check_loss(loss, cls="LinkSettings"):
    if isinstance(loss, GilbertElliott):
        return loss
    if isinstance(loss, bool) or not isinstance(loss, int | float) or not 0 <= loss <= 1:
        raise ParameterError(
            cls, "loss", loss, "must be a probability in [0, 1] (Bernoulli) or a GilbertElliott"
        )
    return float(loss)


def _check_delay(delay, cls="LinkSettings") -> tuple[int, int]:
    if isinstance(delay, int | np.integer) and not isinstance(delay, bool):
        lo = hi = int(delay)
    elif isinstance(delay, Sequence) and len(delay) == 2:
        lo, hi = delay
        if not all(isinstance(v, int | np.integer) and not isinstance(v, bool) for v in delay):
            raise ParameterError(cls, "delay", delay, "the jitter bounds must be whole rounds")
        lo, hi = int(lo), int(hi)
    else:
        raise ParameterError(
            cls, "delay", delay, "give whole sample periods (an int >= 0) or a "
            "range (lo, hi) for a uniform per-packet delay",
        )  # fmt: skip
    if lo < 0:
        raise ParameterError(cls, "delay", delay, "must not be negative (whole periods >= 0)")
    if hi < lo:
        raise ParameterError(cls, "delay", delay, "must have lo <= hi")
    return lo, hi


@dataclass(frozen=True)
class LinkSettings:
    """What one link does: extra delay, loss, and how often it sends.

    ``delay`` counts sample periods *beyond* the one round every sampled link
    has (``consensus.link``): a packet sent at t_k is integrated against from
    t_(k+1+delay). An int, or ``(lo, hi)`` for a uniform per-packet delay.

    Parameters
    ----------
    delay : int or (int, int)
        Extra rounds, constant or uniform per packet on {lo..hi}.
    loss : float or GilbertElliott
        Bernoulli loss probability, or a bursty loss model.
    send_every : int
        The link sends every ``send_every``-th round (period send_every T).
    """

    delay: int | tuple[int, int] = 0
    loss: float | GilbertElliott = 0.0
    send_every: int = 1

    def __post_init__(self):
        object.__setattr__(self, "delay", _check_delay(self.delay))
        object.__setattr__(self, "loss", _check_loss(self.loss))
        k = self.send_every
        if isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 1:
            raise ParameterError(
                "LinkSettings", "send_every", k, "must be a whole number of rounds >= 1"
            )


@dataclass(frozen=True)
class NetworkModel:
    """A modelled network for ``formation_diagram(links="networked", network=...)``.

    Parameters
    ----------
    sample_period : float
        Base round T [s] (default 0.01 s, as ``NetworkedLinks``).
    delay : int or (lo, hi)
        Extra delay in rounds beyond the first (see :class:`LinkSettings`).
    loss : float or GilbertElliott
        Packet loss of every link.
    send_every : int
        Every link sends every ``send_every``-th round (period send_every T).
    seed : int
        Seed of every link's generator (link m uses stream (seed, m)).
    timeout : int, optional
        A receiver drops a neighbour from its average (and the max-distance
        consensus ignores it) when its freshest value is older than this many
        rounds; default: the largest latency + 20 rounds (200 ms at 100 Hz).
    per_link : mapping, optional
        ``{(j, i): LinkSettings}`` overrides for the directed link j -> i
        (0 is the virtual leader).
    """

    sample_period: float = 0.01
    delay: int | tuple[int, int] = 0
    loss: float | GilbertElliott = 0.0
    send_every: int = 1
    seed: int = 0
    timeout: int | None = None
    per_link: Mapping = field(default_factory=dict)

    def __post_init__(self):
        if not (
            isinstance(self.sample_period, int | float)
            and math.isfinite(self.sample_period)
            and self.sample_period > 0
        ):
            raise ParameterError(
                "NetworkModel", "sample_period", self.sample_period, "must be a positive time in s"
            )
        object.__setattr__(self, "sample_period", float(self.sample_period))
        default = LinkSettings(self.delay, self.loss, self.send_every)
        object.__setattr__(self, "delay", default.delay)
        object.__setattr__(self, "loss", default.loss)
        if isinstance(self.seed, bool) or not isinstance(self.seed, int | np.integer):
            raise ParameterError("NetworkModel", "seed", self.seed, "must be an integer")
        per = {}
        for edge, settings in dict(self.per_link).items():
            if not isinstance(settings, LinkSettings):
                raise ValueError(f"per_link[{edge!r}] must be a LinkSettings")
            per[tuple(int(v) for v in edge)] = settings
        object.__setattr__(self, "per_link", per)
        if self.timeout is not None and (
            isinstance(self.timeout, bool)
            or not isinstance(self.timeout, int | np.integer)
            or self.timeout < 1
        ):
            raise ParameterError(
                "NetworkModel", "timeout", self.timeout, "must be whole rounds >= 1"
            )

    def settings(self, src: int, dst: int) -> LinkSettings:
        """Settings of the directed link src -> dst (0 = virtual leader).

        Parameters
        ----------
        src, dst : int
            Sender and receiver (0: the virtual leader).

        Returns
        -------
        LinkSettings
        """
        return self.per_link.get((src, dst), LinkSettings(self.delay, self.loss, self.send_every))

    @property
    def timeout_rounds(self) -> int:
        if self.timeout is not None:
            return int(self.timeout)
        worst = max([self.delay[1], *[s.delay[1] for s in self.per_link.values()]])
        return worst + 1 + 20

    @property
    def latency(self) -> float:
        """Nominal latency of a packet [s]: (1 + lo) T."""
        return (1 + self.delay[0]) * self.sample_period

    def with_(self, **changes) -> NetworkModel:
        return replace(self, **changes)

    def as_dict(self) -> dict:
        loss = self.loss
        return {
            "sample_period": self.sample_period,
            "delay": self.latency,
            "extra_delay_rounds": list(self.delay),
            "loss": loss if isinstance(loss, float) else {"gilbert_elliott": vars(loss)},
            "send_every": self.send_every,
            "seed": int(self.seed),
            "timeout_rounds": self.timeout_rounds,
            "per_link": {f"{a}->{b}": repr(s) for (a, b), s in self.per_link.items()},
        }


# --------------------------------------------------------------------------
# the generator, once in CasADi (SX) and once in numpy: the same exact arithmetic


def _advance(s1, s2, fmod):
    return fmod(_A1 * s1, _M1), fmod(_A2 * s2, _M2)


def _uniform(s1, s2, where):
    z = s1 - s2
    z = where(z < 1, z + (_M1 - 1), z)
    return z / _M1  # in (0, 1)


def _draws(s1, s2, fmod, where):
    """Three uniforms per packet (loss, jitter, Gilbert-Elliott transition) and the next state."""
    out = []
    for _ in range(3):
        s1, s2 = _advance(s1, s2, fmod)
        out.append(_uniform(s1, s2, where))
    return out, (s1, s2)


def stream_seed(seed: int, stream: int) -> tuple[float, float]:
    """Initial generator state of stream ``stream`` for ``seed`` (both in range)."""
    a = (int(seed) * 1_000_003 + int(stream) * 7_919 + 12_345) % int(_M1 - 1) + 1
    b = (int(seed) * 999_983 + int(stream) * 104_729 + 54_321) % int(_M2 - 1) + 1
    return float(a), float(b)


def _loss_params(loss) -> tuple[float, float, float, float]:
    """(p_gb, p_bg, loss_good, loss_bad); Bernoulli(p) is a chain stuck in 'good' with loss p."""
    if isinstance(loss, GilbertElliott):
        return loss.p_gb, loss.p_bg, loss.loss_good, loss.loss_bad
    return 0.0, 1.0, float(loss), float(loss)


def packet_schedule(
    rounds: int,
    seed: int,
    stream: int,
    settings: LinkSettings,
    outages: Sequence[tuple[float, float]] = (),
    sample_period: float = 0.01,
) -> dict:
    """The per-packet draws a link makes, computed in numpy (same arithmetic as the block).

    Parameters
    ----------
    rounds : int
        Number of packets.
    seed, stream : int
        The network's seed and the link's stream.
    settings : LinkSettings
        Delay, loss, ``send_every``.
    outages : sequence of (start, end)
        Times [s] without sending.
    sample_period : float
        Round T [s].

    Returns
    -------
    dict
        ``sent``, ``lost``, ``delay`` (extra rounds) and ``arrival`` (round of
        arrival, -1 if never) per packet k = 0 .. rounds-1.
    """
    s1, s2 = stream_seed(seed, stream)
    lo, hi = settings.delay
    p_gb, p_bg, l_good, l_bad = _loss_params(settings.loss)
    ge = 0.0
    out = {k: np.zeros(rounds, dtype=int) for k in ("sent", "lost", "delay", "arrival")}
    for k in range(rounds):
        (ua, ub, uc), (s1, s2) = _draws(s1, s2, np.fmod, np.where)
        t = k * sample_period
        up = all(not (a - 1e-9 <= t < b - 1e-9) for a, b in outages)
        sent = up and k % settings.send_every == 0
        lost = ua < (l_bad if ge else l_good)
        delay = min(hi, lo + math.floor(ub * (hi - lo + 1)))
        ge = float(uc >= p_bg) if ge else float(uc < p_gb)
        out["sent"][k], out["lost"][k], out["delay"][k] = sent, bool(lost), delay
        out["arrival"][k] = k + delay if (sent and not lost) else -1
    return out


# --------------------------------------------------------------------------
# the link block

_P_SEED, _P_GE, _P_PRESENT, _P_TIMEOUT, _P_OUTAGES = 0, 2, 6, 7, 8


@lru_cache(maxsize=128)
def _link_functions(size: int, lo: int, hi: int, send_every: int, slots: int, T: float):
    """(update, output, nstates, nparams) of a link carrying ``size`` values.

    p = [s1, s2, p_gb, p_bg, loss_good, loss_bad, present0, timeout,
    outage starts (slots), outage ends (slots)]. State x[k]: the D = hi packets
    in flight P_(k-1) .. P_(k-D) with their extra delays, the held view(k-1),
    its age minus one (so the zero state means "the initial value, one round
    old", ERRATA C1: every xi_j(0) = 0 is known), received, the generator
    (s1, s2) and the Gilbert-Elliott state.
    """
    D = hi
    nx = D * size + D + size + 5
    npar = _P_OUTAGES + 2 * slots

    def unpack(x):
        buf = [x[j * size : (j + 1) * size] for j in range(D)]
        o = D * size
        eta = [x[o + j] for j in range(D)]
        o += D
        held = x[o : o + size]
        age_m1, received, s1, s2, ge = (x[o + size + r] for r in range(5))
        return buf, eta, held, age_m1 + 1, received, s1, s2, ge

    def view(t, x, u, p):
        """What round k decides, from the state x[k] and the sender's packet u(t_k)."""
        buf, eta, held, age, received, s1, s2, ge = unpack(x)
        s1 = ca.if_else(s1 == 0, p[_P_SEED], s1)  # the zero state: start this link's stream
        s2 = ca.if_else(s2 == 0, p[_P_SEED + 1], s2)
        (ua, ub, uc), (n1, n2) = _draws(s1, s2, ca.fmod, ca.if_else)
        p_gb, p_bg, l_good, l_bad = (p[_P_GE + r] for r in range(4))
        lost = ua < ca.if_else(ge > 0.5, l_bad, l_good)
        delay = ca.fmin(hi, lo + ca.floor(ub * (hi - lo + 1)))
        ge_next = ca.if_else(ge > 0.5, uc >= p_bg, uc < p_gb)
        up = 1
        for r in range(slots):
            start, end = p[_P_OUTAGES + r], p[_P_OUTAGES + slots + r]
            up = up * (1 - (t >= start - 1e-9) * (t < end - 1e-9))
        sent = up
        if send_every > 1:
            sent = up * (ca.fmod(ca.floor(t / T + 0.5), send_every) == 0)
        eta_now = ca.if_else(sent * (1 - lost) > 0.5, delay, NEVER)
        best, val = age, held
        for j, (e, packet) in enumerate([(eta_now, u), *zip(eta, buf, strict=True)]):
            better = (e <= j) * (j < best)  # arrived by round k and fresher than what we hold
            best = ca.if_else(better, j, best)
            val = ca.if_else(better, packet, val)
        got = ca.fmax(received, best < age)
        return {"buf": buf, "eta": eta, "u": u, "eta_now": eta_now, "val": val, "age": best,
                "received": got, "s": (n1, n2), "ge": ge_next}  # fmt: skip

    def update(t, x, u, p):
        v = view(t, x, u, p)
        buf = [v["u"], *v["buf"][: D - 1]] if D else []
        eta = [v["eta_now"], *v["eta"][: D - 1]] if D else []
        # the view of round k is held during [t_(k+1), t_(k+2)): one round older then
        return ca.vertcat(*buf, *eta, v["val"], v["age"], v["received"], *v["s"], v["ge"])

    def output(t, x, u, p):
        _, _, held, age, received, _, _, _ = unpack(x)
        ever = ca.fmax(received, p[_P_PRESENT])
        valid = (ever > 0.5) * (age <= p[_P_TIMEOUT])
        rows = [held[0:12]]
        if size > 12:
            v = view(t, x, u, p)
            fresh = (ca.fmax(v["received"], p[_P_PRESENT]) > 0.5) * (v["age"] <= p[_P_TIMEOUT])
            rows += [
                ca.if_else(fresh, v["val"][r], -NEUTRAL if (r - 12) % 6 < 3 else NEUTRAL)
                for r in range(12, size)
            ]
        rows += [ca.if_else(ever > 0.5, age, NEVER), valid]
        return ca.vertcat(*rows)

    upd = make_function("network_link_update", update, nx, size, nparams=npar)
    out = make_function("network_link_output", output, nx, size, nparams=npar)
    return upd, out, nx, npar


def network_link(
    network: NetworkModel,
    settings: LinkSettings,
    stream: int,
    msg_size: int = 0,
    outages: Sequence[tuple[float, float]] = (),
    present_at_start: bool = True,
    name: str = "link",
) -> ct.NonlinearIOSystem:
    """One directed link j -> i: delay, jitter, loss, outages; the receiver holds and ages.

    Parameters
    ----------
    network : NetworkModel
        Base round, seed, timeout.
    settings : LinkSettings
        This link's delay, loss and ``send_every``.
    stream : int
        This link's random stream (with ``network.seed``).
    msg_size : int
        Size of the maximum-distance message carried besides xi, dxi (0 for a
        virtual-leader link).
    outages : sequence of (start, end)
        Times [s] during which nothing is sent (a failed link or a failed
        sender); ``end`` may be :data:`NEVER`.
    present_at_start : bool
        False for an edge that appears later: its receiver knows nothing until
        the first packet arrives.
    name : str
        System name.

    Returns
    -------
    control.NonlinearIOSystem
        Discrete-time (period ``network.sample_period``); inputs ``xi[0..5]``,
        ``dxi[0..5]``, ``msg[..]``; outputs ``xi_rx``, ``dxi_rx``, ``msg_now``,
        ``age`` [rounds], ``valid`` (1 while the freshest value is at most
        ``timeout`` rounds old).
    """
    size = 12 + int(msg_size)
    lo, hi = settings.delay
    outages = [(float(a), float(b)) for a, b in outages]
    for a, b in outages:
        if not (a < b):
            raise ValueError(f"{name}: outage ({a}, {b}) must have start < end")
    slots = _OUTAGE_SLOTS * max(1, math.ceil(len(outages) / _OUTAGE_SLOTS))
    upd, out, nx, npar = _link_functions(
        size, lo, hi, settings.send_every, slots, network.sample_period
    )
    starts = [a for a, _ in outages] + [NEVER] * (slots - len(outages))
    ends = [b for _, b in outages] + [NEVER] * (slots - len(outages))
    param = [
        *stream_seed(network.seed, stream),
        *_loss_params(settings.loss),
        1.0 if present_at_start else 0.0,
        float(network.timeout_rounds),
        *starts,
        *ends,
    ]
    inputs = vector_signal("xi", 6) + vector_signal("dxi", 6) + vector_signal("msg", msg_size)
    outputs = vector_signal("xi_rx", 6) + vector_signal("dxi_rx", 6)
    outputs += vector_signal("msg_now", msg_size) + ["age", "valid"]
    states = [f"buf[{k}]" for k in range(hi * size)] + [f"eta[{k}]" for k in range(hi)]
    states += vector_signal("held", size) + ["age_m1", "received", "rng[0]", "rng[1]", "ge"]
    return casadi_nlsys(
        upd,
        out,
        param=param,
        inputs=inputs,
        outputs=outputs,
        states=states,
        name=name,
        dt=network.sample_period,
    )


# --------------------------------------------------------------------------
# the receiver: average over the neighbours it still hears


@lru_cache(maxsize=64)
def _mixer_function(count: int):
    def law(t, x, u, p):
        own = u[0:6]
        weights, xi_sum, dxi_sum = 0, 0, 0
        for s in range(count):
            block = u[6 + 13 * s : 6 + 13 * (s + 1)]
            w = p[s] * block[12]  # a_ij (or b_i) while the link is valid
            weights = weights + w
            xi_sum = xi_sum + w * block[0:6]
            dxi_sum = dxi_sum + w * block[6:12]
        heard = weights > 0
        safe = ca.if_else(heard, weights, 1)
        # nobody heard: hold the own frame (dxi = 0 in (4.4)) until someone is heard again
        xi_nbr = ca.if_else(heard, xi_sum / safe, own)
        dxi_nbr = ca.if_else(heard, dxi_sum / safe, ca.DM.zeros(6))
        return ca.vertcat(xi_nbr, dxi_nbr, heard)

    return make_function(f"neighbour_mixer_{count}", law, 0, 6 + 13 * count, nparams=count)


def neighbour_mixer(weights: Sequence[float], name: str = "mixer") -> ct.NonlinearIOSystem:
    """The weighted averages of (4.4) over the neighbours (and VL) a vehicle still hears.

    xi_nbr_i = sum_j v_j a_ij xi_rx_j / sum_j v_j a_ij with v_j the link's
    ``valid`` flag: with every link valid these are the weights a_ij / eta_i of
    (4.4); a neighbour whose values have timed out is dropped and the rest
    re-weighted. With nobody heard, xi_nbr = xi_i and dxi_nbr = 0: the vehicle
    holds its frame.

    Returns
    -------
    control.NonlinearIOSystem
        Static; inputs ``xi[0..5]`` (own) then per source s ``xi_rx{s}[0..5]``,
        ``dxi_rx{s}[0..5]``, ``valid{s}``; outputs ``xi_nbr``, ``dxi_nbr``,
        ``heard`` (1 while some source is valid).

    Parameters
    ----------
    weights : sequence of float
        a_ij of each neighbour, then b_i if the vehicle hears the leader.
    name : str
        System name.
    """
    weights = np.asarray(weights, dtype=float).reshape(-1)
    if weights.size == 0 or np.any(weights <= 0):
        raise ValueError(f"{name}: needs positive weights, got {weights!r}")
    fcn = _mixer_function(int(weights.size))
    inputs = vector_signal("xi", 6)
    for s in range(weights.size):
        inputs += vector_signal(f"xi_rx{s}", 6) + vector_signal(f"dxi_rx{s}", 6) + [f"valid{s}"]
    outputs = vector_signal("xi_nbr", 6) + vector_signal("dxi_nbr", 6) + ["heard"]
    return casadi_nlsys(None, fcn, param=weights, inputs=inputs, outputs=outputs, name=name)


# --------------------------------------------------------------------------
# the wiring of a modelled network, for formation_diagram


@dataclass
class NetworkWiring:
    """Blocks and connections :func:`modelled_network` adds to a formation diagram."""

    blocks: list
    connections: list
    ignore: list
    links: dict
    """``(src, dst) -> block name`` for every directed link (src 0: the VL)."""


def modelled_network(graph, network: NetworkModel, hops: int, faults=()) -> NetworkWiring:
    """One :func:`network_link` per directed edge and VL link, one mixer per vehicle.

    The sender side is wired from ``consensus{j}.xi/dxi`` and
    ``max_distance{j}.msg`` (``reference_controller.xi_c/dxi_c`` for the VL);
    the receiver side into ``consensus{i}.xi_nbr/dxi_nbr`` (through
    ``mixer{i}``) and ``max_distance{i}.m{slot}``.
    """
    from formation_blocks.network.faults import link_outages

    outages, absent = link_outages(graph, faults)
    A, b = graph.sparse_adjacency, graph.vl_links  # CSR: no n x n array for a swarm
    msg_size = 6 * hops
    blocks, conn, ignore, names = [], [], [], {}

    def wire(dest, src, signal, size, dest_signal=None):
        for k in range(size):
            conn.append([f"{dest}.{dest_signal or signal}[{k}]", f"{src}.{signal}[{k}]"])

    stream = 0
    for i in range(1, graph.n + 1):
        sources = [(j, float(A[i - 1, j - 1])) for j in graph.neighbors(i)]
        if b[i - 1] > 0:
            sources.append((0, b[i - 1]))
        if not sources:
            raise ValueError(f"vehicle {i} hears nobody: add an edge or a VL link")
        mixer = f"mixer{i}"
        blocks.append(neighbour_mixer([w for _, w in sources], name=mixer))
        wire(mixer, f"consensus{i}", "xi", 6)
        for s, (j, _) in enumerate(sources):
            name = f"link{j}_{i}" if j else f"leader_link{i}"
            names[(j, i)] = name
            blocks.append(
                network_link(
                    network,
                    network.settings(j, i),
                    stream,
                    msg_size=msg_size if j else 0,
                    outages=outages[(j, i)],
                    present_at_start=(j, i) not in absent,
                    name=name,
                )
            )
            stream += 1
            if j:
                wire(name, f"consensus{j}", "xi", 6)
                wire(name, f"consensus{j}", "dxi", 6)
                wire(name, f"max_distance{j}", "msg", msg_size)
                slot = graph.neighbors(i).index(j)
                wire(f"max_distance{i}", name, "msg_now", msg_size, f"m{slot}")
            else:
                wire(name, "reference_controller", "xi_c", 6, "xi")
                wire(name, "reference_controller", "dxi_c", 6, "dxi")
            wire(mixer, name, "xi_rx", 6, f"xi_rx{s}")
            wire(mixer, name, "dxi_rx", 6, f"dxi_rx{s}")
            conn.append([f"{mixer}.valid{s}", f"{name}.valid"])
            ignore.append(f"{name}.age")
        wire(f"consensus{i}", mixer, "xi_nbr", 6)
        wire(f"consensus{i}", mixer, "dxi_nbr", 6)
        ignore.append(f"{mixer}.heard")
    return NetworkWiring(blocks, conn, ignore, names)


# --------------------------------------------------------------------------
# what the network costs


def consensus_lag(response, start: float = 0.5, end: float | None = None) -> dict:
    """J_xi: how far each vehicle's frame lags the controlled reference frame [m s].

    J_xi,i = integral over [start, end] of sum_{k = x, y, z} |xi_c,k - xi_i,k|
    (the position part of xi; ERRATA C9's interval, as J_total). With ideal
    links xi_i = xi_c and J_xi = 0; a late or lossy network, or a vehicle cut
    off from the virtual leader, makes it grow. J_total (5.14) cannot show
    this: it compares each vehicle with its *own* desired position, which
    follows xi_i, not xi_c.

    Parameters
    ----------
    response : control.TimeResponseData
        A formation run (signals ``xi_c`` and ``xi1``..``xin``).
    start, end : float, optional
        The interval [s]; by default 0.5 s to the last sample.

    Returns
    -------
    dict
        ``J_xi`` (list, per vehicle [m s]) and ``J_xi_total`` (their sum).
    """
    from formation_blocks.metrics import _integral, signal, vehicle_count

    time = np.asarray(response.time)
    xc = signal(response, "xi_c", 6)[:3]
    lag = np.stack(
        [
            np.abs(xc - signal(response, f"xi{i}", 6)[:3]).sum(axis=0)
            for i in range(1, vehicle_count(response) + 1)
        ]
    )
    J = _integral(time, lag, start, end)
    return {"J_xi": J.tolist(), "J_xi_total": float(J.sum())}
