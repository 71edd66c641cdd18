"""What a run may ask for, checked before anything is built.

The run's length and output step (whole output steps, ERRATA C9's J window), the
swarm size, and the network's link rounds, delays and failure schedules: each is
refused in one line naming the value and the bound (docs/benchmarks.md states
what the bounds cost), so that no file or flag can reach an allocation the
machine cannot make.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence

from formation_blocks.metrics import J_START

__all__ = [
    "THESIS_DURATION",
    "OUTPUT_STEP",
    "TIME_TOLERANCE",
    "DurationError",
    "MAX_VEHICLES",
    "SwarmSizeError",
    "check_swarm_size",
    "MAX_LINK_ROUNDS",
    "MAX_DELAY_ROUNDS",
    "MAX_OUTAGES_PER_LINK",
    "NetworkBoundError",
    "check_network_size",
    "is_multiple",
    "check_duration",
    "check_run_duration",
]

THESIS_DURATION = 12.0
"""t_sim of Section 5.2.3 [s]."""
OUTPUT_STEP = 0.01
"""Spacing of the reported samples [s] (the integrator's step is finer)."""

TIME_TOLERANCE = 1e-9
"""Relative tolerance when one time must be a whole number of another."""


class DurationError(ValueError):
    """A run length or output step that cannot be simulated.

    Parameters
    ----------
    key : str
        ``"duration"`` or ``"output_step"``: the value that is wrong.
    value : object
        The value given.
    problem : str
        What is wrong, starting with the value (``"12.005 s is not ..."``).
    """

    def __init__(self, key: str, value, problem: str):
        self.key, self.value, self.problem = key, value, problem
        super().__init__(f"{key} = {problem}")

    def __reduce__(self):  # pickled with its arguments (a Dask worker's error reaches the client)
        return type(self), (self.key, self.value, self.problem)


MAX_VEHICLES = 5000
"""Largest swarm a run may ask for (n = 1000 runs in ~650 MiB; see docs/benchmarks.md)."""


class SwarmSizeError(ValueError):
    """A swarm too large to build on a workstation, refused before anything is built.

    Parameters
    ----------
    n : int
        The number of vehicles asked for.
    """

    def __init__(self, n: int):
        states = 20 * n  # 12 vehicle + 8 consensus states per vehicle (n = 6: 120)
        gib = 0.5 * n / 1024  # measured: about 0.5 MiB of peak memory per vehicle at n = 1000
        self.n = n
        self.problem = (
            f"n = {n} vehicles would be a model of about {states:,} states needing about "
            f"{gib:,.0f} GiB to build; at most {MAX_VEHICLES} vehicles are supported"
        )
        super().__init__(self.problem)

    def __reduce__(self):  # pickled with its argument
        return type(self), (self.n,)


def check_swarm_size(n) -> None:
    """Raise :class:`SwarmSizeError` for more than :data:`MAX_VEHICLES` vehicles.

    Parameters
    ----------
    n : int or None
        The number of vehicles (None: the default formation).
    """
    if isinstance(n, int) and n > MAX_VEHICLES:
        raise SwarmSizeError(n)


MAX_LINK_ROUNDS = 10**7
"""Most link rounds (duration / links' sample period) one run may take: every round is a
discrete update of every link that the engine steps through one by one (the thesis run
has 1200)."""
MAX_DELAY_ROUNDS = 1000
"""Largest extra delay of a link [rounds]: each round of delay is a packet buffer of the
link's states, so the model grows with it."""
MAX_OUTAGES_PER_LINK = 1000
"""Most outages a random failure schedule may give one link on average (horizon / (mttf +
mttr)): each outage is a term of the link's model."""


class NetworkBoundError(ValueError):
    """A network or failure schedule too large to build, refused before anything is built.

    Parameters
    ----------
    key : str
        The setting that is too large (``"sample_period"``, ``"delay"``, ``"mttf"``).
    value : object
        Its value.
    problem : str
        What it would cost and how to fix it.
    """

    link: tuple | None = None
    """The directed link (j, i) of a ``per_link`` delay, else None."""

    def __init__(self, key: str, value, problem: str, link: tuple | None = None):
        self.key, self.value, self.problem, self.link = key, value, problem, link
        super().__init__(f"{key} = {value!r}: {problem}")

    def __reduce__(self):  # pickled with its arguments
        return type(self), (self.key, self.value, self.problem, self.link)


def _delays(network) -> list[tuple[str, int, tuple | None]]:
    """(key, largest extra delay in rounds, link) of a network and of each of its own links."""
    delay = getattr(network, "delay", None)
    if not isinstance(delay, tuple):  # NetworkedLinks: one period, no extra delay
        return []
    out = [("delay", int(delay[1]), None)]
    for link, settings in getattr(network, "per_link", {}).items():
        out.append((f"per_link[{link}].delay", int(settings.delay[1]), link))
    return out


def check_network_size(duration: float, network=None, faults: Sequence = ()) -> None:
    """Refuse a network or failure schedule that would be too large to build or to run.

    Counts what the run would need before anything is built: the link rounds
    (:data:`MAX_LINK_ROUNDS`), each link's packet buffer (:data:`MAX_DELAY_ROUNDS`) and the
    outages a random failure schedule draws per link (:data:`MAX_OUTAGES_PER_LINK`).

    Parameters
    ----------
    duration : float
        Simulated time [s].
    network : NetworkModel or NetworkedLinks, optional
        The links (None: ideal links, nothing to count).
    faults : sequence, optional
        The run's faults; :class:`~formation_blocks.network.faults.RandomLinkFailures`
        are counted.

    Raises
    ------
    NetworkBoundError
        Naming the setting, what it would cost and the limit.
    """
    period = getattr(network, "sample_period", None)
    if period is not None:
        rounds = float(duration) / float(period)
        if not rounds <= MAX_LINK_ROUNDS:
            raise NetworkBoundError(
                "sample_period", period,
                f"{rounds:.3g} link rounds over {float(duration):g} s, more than the "
                f"{MAX_LINK_ROUNDS:.0e} a run may take; give a longer sample period or a "
                "shorter duration",
            )  # fmt: skip
    for where, rounds, link in _delays(network):
        if rounds > MAX_DELAY_ROUNDS:
            raise NetworkBoundError(
                where, rounds,
                f"an extra delay of {rounds:,} rounds is more than {MAX_DELAY_ROUNDS:,} "
                "(each round of delay is a buffer of the link's states); give a longer "
                "sample period and fewer rounds of delay", link,
            )  # fmt: skip
    for fault in faults:
        mttf, mttr = getattr(fault, "mttf", None), getattr(fault, "mttr", None)
        if mttf is None or mttr is None:
            continue
        horizon = float(getattr(fault, "horizon", duration))
        outages = horizon / (float(mttf) + float(mttr))
        if not outages <= MAX_OUTAGES_PER_LINK:
            raise NetworkBoundError(
                "mttf", mttf,
                f"with mttr = {mttr!r} a link would fail about {outages:.3g} times in "
                f"{horizon:g} s, more than {MAX_OUTAGES_PER_LINK}; give longer times "
                "(mttf + mttr at least duration / 1000)",
            )  # fmt: skip


def is_multiple(big: float, small: float) -> bool:
    """True if ``big`` is a whole number (>= 1) of ``small``, to :data:`TIME_TOLERANCE`.

    Parameters
    ----------
    big, small : float
        Positive times [s].

    Returns
    -------
    bool
    """
    ratio = big / small
    whole = round(ratio)
    return whole >= 1 and abs(ratio - whole) <= TIME_TOLERANCE * max(1.0, ratio)


def check_duration(
    duration,
    output_step: float | None = None,
    *,
    shortest: float = 0.0,
    longest: float = math.inf,
) -> float:
    """Check a run length (and its output step); the one check every entry point uses.

    :func:`run_formation`, the scenario's ``[run]`` table, the Chapter 5 study
    and its ``--duration`` option all call this.

    Parameters
    ----------
    duration : float
        Simulated time [s]: finite and positive (or in ``[shortest, longest]``).
    output_step : float, optional
        Spacing of the reported samples [s]; if given, it must be positive, at
        most ``duration``, and ``duration`` a whole number of it.
    shortest, longest : float, optional
        Range the caller accepts [s]; by default any positive time.

    Returns
    -------
    float
        ``duration`` as a float.

    Raises
    ------
    DurationError
        Naming ``duration`` or ``output_step`` and the problem.

    Examples
    --------
    >>> check_duration(12.0, 0.01)
    12.0
    >>> try:
    ...     check_duration(1.005, 0.01)
    ... except DurationError as err:
    ...     print(err.key, "-", err.problem)
    duration - 1.005 s is not a whole number of output steps of 0.01 s: round it to 1 s
    """
    if isinstance(duration, bool) or not isinstance(duration, numbers.Real):
        raise DurationError("duration", duration, f"{duration!r} is not a number of seconds")
    value = float(duration)
    if not (math.isfinite(value) and value > 0):
        raise DurationError("duration", duration, f"{duration!r}: must be a positive time in s")
    if not shortest <= value <= longest:
        raise DurationError(
            "duration", duration, f"{value:g} s: must lie in [{shortest:g}, {longest:g}] s"
        )
    if output_step is None:
        return value
    if isinstance(output_step, bool) or not (
        isinstance(output_step, int | float) and math.isfinite(output_step) and output_step > 0
    ):
        raise DurationError(
            "output_step", output_step, f"{output_step!r}: must be a positive time in s"
        )
    if output_step > value * (1 + TIME_TOLERANCE):
        raise DurationError(
            "output_step",
            output_step,
            f"{output_step:g} s is longer than the duration {value:g} s",
        )
    if not is_multiple(value, output_step):
        raise DurationError(
            "duration",
            duration,
            f"{value:g} s is not a whole number of output steps of {output_step:g} s: "
            f"round it to {max(1, round(value / output_step)) * output_step:g} s",
        )
    return value


def check_run_duration(duration) -> float:
    """:func:`check_duration`, and long enough for J (5.13)-(5.14) to be measured.

    Parameters
    ----------
    duration : float
        Simulated time [s].

    Returns
    -------
    float
        ``duration``, checked.

    Raises
    ------
    DurationError
        If the run ends before J starts (ERRATA C9) or is not a valid duration.
    """
    duration = check_duration(duration)
    if duration < J_START:
        raise DurationError(
            "duration", duration,
            f"{duration:g} s ends before J (5.13)-(5.14) starts at {J_START:g} s (ERRATA C9): "
            f"run for at least {J_START:g} s, or simulate the diagram with fb.simulate",
        )  # fmt: skip
    return duration
