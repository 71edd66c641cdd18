"""The errata and conventions of ``ERRATA.md``, written once, for every summary.

The thesis's printed equations that are wrong (E1-E10) and the choices the
project makes where it is silent (C1-C10) are listed in ``docs/errata.md`` (from
``ERRATA.md``). This module is their one typed copy in the code: every
``summary.json`` -- the scenario runs, the Chapter 5 study, the hover study and
the sweeps -- takes the text of an entry from here and adds only the settings
its run used, with :func:`summary_entry` / :func:`conventions_summary`.

>>> from formation_blocks.core.conventions import ENTRIES, summary_entry
>>> ENTRIES["C6"].key
'C6_limits_velocity'
>>> summary_entry("C6", "zero")["default"]
False
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

__all__ = [
    "ENTRIES",
    "ERRATA_IDS",
    "CONVENTION_IDS",
    "Entry",
    "conventions_summary",
    "summary_entry",
]


@dataclass(frozen=True)
class Entry:
    """One item of ``ERRATA.md``.

    Parameters
    ----------
    id : str
        ``"E1"`` ... ``"E10"`` (erratum) or ``"C1"`` ... ``"C10"`` (convention).
    name : str
        Short snake_case topic; ``key`` is ``f"{id}_{name}"``.
    where : str
        The thesis equations, table or section concerned.
    text : str
        What the project implements (the corrected form, or the default convention).
    choices : dict of str to str, optional
        For a selectable convention: each option's description; the first is the default.
    setting : str, optional
        For a selectable convention: the library option that selects it
        (``links``, ``limits_velocity``, ``graph``); a summary reports the
        choice under this name.
    """

    id: str
    name: str
    where: str
    text: str
    choices: Mapping[str, str] = field(default_factory=dict)
    setting: str = ""

    @property
    def kind(self) -> Literal["erratum", "convention"]:
        """``"erratum"`` for E entries, ``"convention"`` for C entries."""
        return "erratum" if self.id.startswith("E") else "convention"

    @property
    def key(self) -> str:
        """The entry's name in a summary, e.g. ``"C6_limits_velocity"``."""
        return f"{self.id}_{self.name}"

    @property
    def default(self) -> str | None:
        """The default choice of a selectable convention (None otherwise)."""
        return next(iter(self.choices), None)


_ENTRIES = (
    # ------------------------------------------------------------------ errata
    Entry("E1", "rotation_order", "(3.3), (A.4) text",
          "W R_B = Rz(psi) Ry(theta) Rx(phi) (the printed matrix); the reference frame uses "
          "the same order, W R_R = Rz(gamma) Ry(beta) Rx(alpha), consistent with (4.12)"),
    Entry("E2", "roll_pd", "(3.59)", "u2 = k1phi e_phi - k2phi phidot (printed: e_theta)"),
    Entry("E3", "y_law", "(3.60)",
          "phi_des = -(k1y e_y - k2y ydot), then clipped to +-phi_max: with (3.53) "
          "ydd = -g phi the printed law makes the y loop unstable"),
    Entry("E4", "yaw_rate_dynamics", "(3.23)",
          "(Ixx - Iyy) p q / Izz (from (3.17)); unused by the simplified model (3.25)-(3.27)"),
    Entry("E5", "reference_pd", "(4.16)",
          "u^r = ddxi^r + kd^r (dxi^r - dxi_contr) + kp^r (xi^r - xi_contr), as (4.17)-(4.18) "
          "require"),
    Entry("E6", "G_matrix", "(4.24), row 2, column 1",
          "G(d) = -[d]x W R_E, derived symbolically from (4.10) (printed row 2, column 1 has "
          "the wrong sign)"),
    Entry("E7", "qp_lower_bound", "(4.38), right-hand side, 2nd block", "lower corridor bound -a_quadneg, as (4.31) says"),
    Entry("E8", "consensus_performance", "(5.11)", "J_alpha integrates |alpha^r - alpha_i|"),
    Entry("E9", "gravity_unit", "Table 5.2", "g in m/s^2"),
    Entry("E10", "line_axis", "(5.1)", "the line lies on the y axis of the reference frame"),
    # ------------------------------------------------------------- conventions
    Entry("C1", "initial_state", "Section 5.2",
          "vehicles at rest, level, at their desired positions r_rel,i (xi^r(0) = 0); every "
          "xi_i(0) = 0, xi_contr(0) = dxi_contr(0) = 0"),
    Entry("C2", "feed_forward", "(3.51), (3.60)",
          "off: the position loops use the position error and the vehicle's own velocity only"),
    Entry("C3", "thrust_and_tilt_clipping", "(3.35), Table 5.2",
          "u1 from (3.35) clipped to [0, ft_max] after the feedback linearization; theta_des, "
          "phi_des clipped to +-theta_max, +-phi_max"),
    Entry("C4", "links", "(4.4)",
          "the algebraic loop of (4.4) across the network",
          {"ideal": "(4.4) solved exactly (e_i = -kappa e_i whatever the graph), "
                    "maximum distance converged at once",
           "networked": "xi_j and dxi_j sampled, delivered one period later; "
                        "maximum distance one hop per round"}, "links"),
    Entry("C5", "zeta_offsets", "(4.6)-(4.8)",
          "zeta spreads the world-frame desired offsets p_i = W R_R(delta_i) r_rel,i; "
          "zeta_i(0) = [p_i; p_i]"),
    Entry("C6", "limits_velocity", "(3.61)-(3.64)",
          "velocity at which the drag-dependent limits are evaluated",
          {"point": "each extreme point's velocity on the controlled frame, dr_c + omega x d",
           "origin": "the reference origin's velocity dr_c",
           "zero": "zero velocity (the constant limits of Table 5.1)"}, "limits_velocity"),
    Entry("C7", "qp_timing", "(4.38)",
          "the QP is solved at every evaluation of the reference controller (continuous time)"),
    Entry("C8", "graph", "Figure 5.4, Section 5.2.1",
          "the communication graph (Figure 5.4 is not in the text); undirected, as the "
          "consensus laws assume",
          {"thesis": "the thesis tree: undirected edges 1-2, 1-3, 3-4, 4-5, 2-6, VL linked to "
                     "vehicle 1 only (vehicle 5 has three vehicles between it and the VL)",
           "erdos_renyi": "a random spanning tree from G(n, p) (Section 5.2.1), seeded",
           "edges": "an explicit edge list"}, "graph"),
    Entry("C9", "performance", "(5.13)-(5.14)",
          "J_ri = integral from 0.5 s to the end of ||r_i^d - r_i||_1 dt, r_i^d from vehicle "
          "i's own xi_i (4.5); J_total = sum J_ri (trapezoid on the output samples)"),
    Entry("C10", "trajectory", "(5.5)-(5.10)",
          "piecewise-constant ddxi^r, integrated exactly (the thesis's: the printed intervals "
          "of (5.5)-(5.10), 12 s)"),
)  # fmt: skip

ENTRIES: dict[str, Entry] = {e.id: e for e in _ENTRIES}
"""Every entry of ``ERRATA.md`` by id (``"E1"`` ... ``"C10"``), in document order."""
ERRATA_IDS: tuple[str, ...] = tuple(i for i in ENTRIES if i.startswith("E"))
"""``"E1"`` ... ``"E10"``."""
CONVENTION_IDS: tuple[str, ...] = tuple(i for i in ENTRIES if i.startswith("C"))
"""``"C1"`` ... ``"C10"``."""


def summary_entry(id: str, choice: str | None = None, **settings: Any) -> dict[str, Any]:
    """One entry of a summary's ``conventions``: the text from here, plus the run's settings.

    Parameters
    ----------
    id : str
        ``"E1"`` ... ``"C10"``.
    choice : str, optional
        For a selectable convention (C4, C6): the option the run used; the
        default option when omitted.
    **settings
        Values the run used (JSON-ready), e.g. ``kappa=100.0``.

    Returns
    -------
    dict
        ``value`` (the text; for a selectable convention, the chosen option's
        description), ``where``, for a selectable one the choice under the
        name of its :attr:`Entry.setting` and ``default`` (whether it is the
        default option), then ``settings``.

    Raises
    ------
    KeyError
        If ``id`` is not an entry, or ``choice`` not one of its options.
    """
    try:
        entry = ENTRIES[id]
    except KeyError:
        raise KeyError(f"no ERRATA entry {id!r}: choose from {', '.join(ENTRIES)}") from None
    out: dict[str, Any] = {"value": entry.text, "where": entry.where}
    if entry.choices:
        choice = entry.default if choice is None else choice
        if choice not in entry.choices:
            raise KeyError(f"{id}: no option {choice!r}; choose from {', '.join(entry.choices)}")
        out.update({"value": f"{choice}: {entry.choices[choice]}", entry.setting: choice,
                    "default": choice == entry.default})  # fmt: skip
    elif choice is not None:
        raise KeyError(f"{id} has no options; got choice {choice!r}")
    out.update(settings)
    return out


def conventions_summary(
    ids: Iterable[str] = ENTRIES, **entries: Mapping[str, Any]
) -> dict[str, dict[str, Any]]:
    """The ``conventions`` block of a summary, keyed ``"<id>_<name>"`` in document order.

    Parameters
    ----------
    ids : iterable of str, optional
        The entries that apply to the run (all by default).
    **entries
        Entries already made by :func:`summary_entry`, by id (``C4=...``);
        the others of ``ids`` get their plain text.

    Returns
    -------
    dict
        ``{"E1_rotation_order": {"value": ..., "where": ...}, ...}``.

    Raises
    ------
    KeyError
        If an entry is given for an id not in ``ids``.
    """
    ids = list(ids)
    extra = sorted(set(entries) - set(ids))
    if extra:
        raise KeyError(f"entries {extra} given but not among the ids {ids}")
    return {
        ENTRIES[i].key: dict(entries[i]) if i in entries else summary_entry(i)
        for i in ENTRIES
        if i in ids
    }
