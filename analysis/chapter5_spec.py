"""What the Chapter 5 study produces: its figures, runs and constants.

The figure list (:data:`FIGURES`, one :class:`FigureSpec` per thesis figure),
the names of the three formation runs and the container that holds them
(:class:`Chapter5Runs`), shared by :mod:`analysis.chapter5` (the runs, the
figures, the command) and :mod:`analysis.chapter5_summary` (``summary.json``,
``summary.md``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from formation_blocks.run import FormationRun

__all__ = [
    "FIGURES",
    "FigureSpec",
    "Chapter5Runs",
    "HOVER_KEYS",
    "MAX_DURATION",
    "MIN_DURATION",
    "RUN_NAMES",
    "SNAPSHOT_CAPTIONS",
    "SNAPSHOT_TIMES",
    "ZETA_VEHICLE",
]


@dataclass(frozen=True)
class FigureSpec:
    """One figure of thesis Chapter 5 and the file that reproduces it."""

    number: str
    """Thesis figure number, e.g. ``"5.9"``."""
    caption: str
    """The thesis caption."""
    shows: str
    """What the reproduction draws."""

    @property
    def filename(self) -> str:
        """``fig5_09.png`` for Figure 5.9."""
        chapter, index = self.number.split(".")
        return f"fig{chapter}_{int(index):02d}.png"


FIGURES: tuple[FigureSpec, ...] = (
    FigureSpec("5.1", "Step response of the altitude controller.",
               "1 m step in z_des: linearized vs saturated nonlinear vehicle (analysis.hover)"),
    FigureSpec("5.2", "Step response of cascaded controller in x-axis direction.",
               "1 m step in x_des, with the pitch command and its limit (analysis.hover)"),
    FigureSpec("5.3", "Step response of cascaded controller in y-axis direction.",
               "1 m step in y_des, with the roll command and its limit (analysis.hover)"),
    FigureSpec("5.4", "Minimum spanning tree for G with VL connection.",
               "the thesis tree (ERRATA C8), vehicles layered by hop distance from the VL"),
    FigureSpec("5.5", "Evolution of the virtual reference frame state xi^r.",
               "xi^r(t): origin position and Euler angles, trajectory (5.5)-(5.10)"),
    FigureSpec("5.6", "Consensus algorithm for alpha_i value of xi_i.",
               "alpha_i of every vehicle vs alpha^r and the error, networked links, no correction"),
    FigureSpec("5.7", "Performance of consensus algorithm for alpha_i value of xi_i.",
               "J_alpha (5.11) per vehicle as bars, annotated with the hop distance"),
    FigureSpec("5.8", "Maximum distance estimate zeta_3 of vehicle three and true values zeta^r.",
               "zeta_3 vs zeta^r (max and min per axis), ideal links and networked links"),
    FigureSpec("5.9", "Vehicle positions for four instants of time without reference correction.",
               "3-D snapshots: desired (dots), actual (diamonds), frame cube, origin trajectory"),
    FigureSpec("5.10", "Required acceleration a_max1 and quadrotor limits without reference "
               "correction.", "a_max1 (4.10) per axis with the velocity-dependent corridor"),
    FigureSpec("5.11", "Required acceleration a_max2 and quadrotor limits without reference "
               "correction.", "a_max2 (4.11) per axis with the velocity-dependent corridor"),
    FigureSpec("5.12", "Vehicle positions for four instants of time with reference correction.",
               "3-D snapshots as Figure 5.9, with correction"),
    FigureSpec("5.13", "Required acceleration a_max1 and quadrotor limits with reference "
               "correction.", "a_max1 (4.10) per axis with the corridor, with correction"),
    FigureSpec("5.14", "Required acceleration a_max2 and quadrotor limits with reference "
               "correction.", "a_max2 (4.11) per axis with the corridor, with correction"),
    FigureSpec("5.15", "Controlled reference state xi^r_contr versus xi^r.",
               "translation: x_c, y_c, z_c of xi_contr vs xi^r, value and rate"),
    FigureSpec("5.16", "Controlled reference state xi^r_contr versus xi^r.",
               "rotation: alpha, beta, gamma of xi_contr vs xi^r, value and rate"),
    FigureSpec("5.17", "Correction vector c_a.", "the six components of c_a over time"),
    FigureSpec("5.18", "Total formation performance.",
               "J_total (5.14) with and without correction as bars, and running over time"),
    FigureSpec("5.19", "Vehicle performance without reference correction.",
               "running J_ri (5.13) per vehicle, without correction"),
    FigureSpec("5.20", "Vehicle performance with reference correction.",
               "running J_ri (5.13) per vehicle, with correction"),
)  # fmt: skip
"""Figures 5.1-5.20: number, thesis caption, what the file shows."""

_FIGURE = {spec.number: spec for spec in FIGURES}

SNAPSHOT_TIMES = (2.0, 5.0, 8.0, 12.0)
"""Instants of Figures 5.9 and 5.12 [s] for the 12-s run (scaled for other durations)."""
SNAPSHOT_CAPTIONS = ("rising", "rotation sets in", "after the rotation", "end")
"""What the thesis says each panel a)-d) shows (Section 5.5.1)."""

ZETA_VEHICLE = 3
"""Vehicle whose maximum-distance estimate Figure 5.8 plots."""

RUN_NAMES = ("with_correction", "without_correction", "networked")
"""Keys of the three formation runs in ``timing`` and :class:`Chapter5Runs`."""

HOVER_KEYS = ("poles", "step_info", "accel_limits", "terminal_velocity")
"""Keys of the hover study's summary that ``summary.json`` carries at its top level."""

MIN_DURATION = 1.0
"""Shortest run [s]: the performance integrals (5.13) start at 0.5 s (ERRATA C9)."""
MAX_DURATION = 600.0
"""Longest run the command line accepts [s]."""


@dataclass
class Chapter5Runs:
    """The three formation runs of Chapter 5 (see :func:`thesis_runs`).

    Attributes
    ----------
    with_correction, without_correction : FormationRun
        Ideal links, reference correction on / off.
    networked : FormationRun
        Networked links, no correction; its response also has ``zeta{i}[k]``,
        the maximum-distance estimate of vehicle ``zeta_vehicle``.
    zeta_vehicle : int
        The vehicle of Figure 5.8.
    timing : dict
        Wall seconds of each run (build, simulation and metrics).
    """

    with_correction: FormationRun
    without_correction: FormationRun
    networked: FormationRun
    zeta_vehicle: int
    timing: dict[str, float] = field(default_factory=dict)
