"""The registry of reference controllers: a kind maps to its builder and what it declares.

A governor is one module that builds its blocks and registers them with
:func:`register_governor`; :func:`formation_blocks.formation_diagram`,
the scenario files (``[correction] kind``), the sweeps, the documentation and
the studies all read this registry, so nothing else lists the kinds.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from formation_blocks.blocks.params import QuadrotorParams, ReferenceControllerParams
from formation_blocks.core.renames import renamed_keywords

if TYPE_CHECKING:
    from formation_blocks.blocks.governors.common import GovernorSettings

__all__ = [
    "GOVERNOR_KINDS",
    "GovernorKind",
    "ReferenceStage",
    "reference_stage",
    "register_governor",
]

READABLE = frozenset({"shape", "trajectory", "vehicle"})
"""What a build may read as values: r_rel,i, the trajectory, the vehicle constants."""


@dataclass(frozen=True)
class GovernorKind:
    """A kind of reference controller and what the rest of the library needs to know of it.

    Attributes
    ----------
    name : str
        The kind, as ``correction=`` and ``[correction] kind`` name it.
    build : callable
        ``build(vehicle, controller, settings, limits_velocity, solver, shape,
        trajectory) -> (blocks, governed_by, exports)``, and with the keyword
        ``fleet`` (each vehicle's QuadrotorParams) where the kind can keep a
        mixed fleet's limits: the python-control
        blocks of the stage (one named ``reference_controller``, with the thesis
        block's signals), the name of the block that feeds it its reference (or
        None), and ``(spec, output name)`` pairs of diagnostics to export.
    reads : frozenset of str
        The inputs whose *values* the build reads (:data:`READABLE`): they are
        fixed in the built model, not python-control params, so a run with other
        values needs a model of its own (``diagram.info["fixed_params"]``).
    marker : str
        The matplotlib marker the studies draw it with.
    description : str
        One line for the documentation.
    holds_uncommanded : bool
        Whether the kind claims to keep the frame still about the axes the command
        never turns (uncommanded rotation at most 0.01 rad, during the command and
        after it ends) with its default settings; ``formation-blocks study
        governors`` and the tests check the claim on every kind that makes it.
    """

    name: str
    build: Callable
    reads: frozenset = frozenset()
    marker: str = "o"
    description: str = ""
    holds_uncommanded: bool = False

    def __post_init__(self) -> None:
        if not self.name.isidentifier():
            raise ValueError(f"governor name {self.name!r} must be an identifier (e.g. 'my_mpc')")
        unknown = set(self.reads) - READABLE
        if unknown:
            raise ValueError(
                f"governor {self.name!r}: reads {sorted(unknown)} are unknown; "
                f"choose from {sorted(READABLE)}"
            )


GOVERNOR_KINDS: dict[str, GovernorKind] = {}
"""Every registered kind, in registration order (``thesis`` first)."""


def register_governor(kind: GovernorKind, replace: bool = False) -> GovernorKind:
    """Add ``kind`` to :data:`GOVERNOR_KINDS` (``replace=True`` to redefine one).

    Parameters
    ----------
    kind : GovernorKind
        The kind.
    replace : bool
        Allow a kind of the same name to be replaced.

    Returns
    -------
    GovernorKind
        ``kind``, so that a module can keep it.

    Raises
    ------
    ValueError
        If a kind of that name is registered and ``replace`` is False.
    """
    if kind.name in GOVERNOR_KINDS and not replace:
        raise ValueError(
            f"a governor named {kind.name!r} is registered already: pick another name, "
            "or pass replace=True"
        )
    GOVERNOR_KINDS[kind.name] = kind
    return kind


@dataclass
class ReferenceStage:
    """The blocks between the trajectory and the formation, and their wiring.

    :func:`formation_blocks.formation_diagram` adds ``blocks``, the
    connections of :meth:`wiring` and the ``exports``.
    """

    kind: str
    """Which reference controller this is: a kind of :data:`GOVERNOR_KINDS`."""
    blocks: list
    """The python-control blocks of the stage (the controller, and the governor for mpc)."""
    governed_by: str | None = None
    """Name of the block that feeds the controller its reference (mpc), or None."""
    exports: list = field(default_factory=list)
    """(spec, output name) of the stage's own diagnostics."""

    def wiring(self, zeta_source: str) -> list[list[str]]:
        """Connections: trajectory (-> governor) -> reference_controller; zeta -> both."""
        conn = []
        source = self.governed_by or "reference_trajectory"
        for sig in ("xi_r", "dxi_r", "ddxi_r"):
            for k in range(6):
                conn.append([f"reference_controller.{sig}[{k}]", f"{source}.{sig}[{k}]"])
        targets = ["reference_controller"] + ([self.governed_by] if self.governed_by else [])
        for target in targets:
            for k in range(3):
                conn.append([f"{target}.d_max[{k}]", f"{zeta_source}.zeta[{k}]"])
                conn.append([f"{target}.d_min[{k}]", f"{zeta_source}.zeta[{k + 3}]"])
        return conn


@renamed_keywords(quad_params="vehicle", params="controller")
def reference_stage(
    kind: str = "thesis",
    vehicle: QuadrotorParams | None = None,
    controller: ReferenceControllerParams | None = None,
    correction: bool = True,
    limits_velocity: str = "point",
    solver: str = "daqp",
    shape=None,
    trajectory=None,
    settings: GovernorSettings | None = None,
    fleet=None,
) -> ReferenceStage:
    """The reference controller of kind ``kind`` (a kind of :data:`GOVERNOR_KINDS`), ready to wire.

    ``thesis`` is :func:`~formation_blocks.blocks.reference.reference_controller`
    unchanged (``correction=False`` gives the pure PD whatever the kind).

    Parameters
    ----------
    kind : str
        A registered kind (:data:`GOVERNOR_KINDS`).
    vehicle : QuadrotorParams, optional
        Vehicle constants for the limits (3.61)-(3.66); Table 5.2 when None.
    controller : ReferenceControllerParams, optional
        PD gains (4.16) and QP weights (4.19); the thesis values when None.
    correction : bool
        False gives the pure PD (4.16) whatever ``kind`` is.
    limits_velocity : {"point", "origin", "zero"}
        Velocity at which the limits are evaluated (ERRATA C6).
    solver : str
        CasADi conic plugin for the QP (one of ``QP_SOLVERS``).
    shape : array_like (n, 3), optional
        The offsets r_rel,i (``per_vehicle``, and the inner QP of ``mpc``).
    trajectory : optional
        The commanded trajectory the ``mpc`` governor plans along.
    settings : GovernorSettings, optional
        The governors' own settings; the defaults when None.
    fleet : sequence of QuadrotorParams, optional
        Each vehicle's constants (a fleet whose vehicles differ): the QPs read
        every vehicle's limits, the bounding-box rows at the weakest vehicle's
        and the per-vehicle rows at each vehicle's own; the ``mpc`` plan keeps
        the weakest vehicle's corridor (its inner QP each vehicle's own).

    Returns
    -------
    ReferenceStage
        The blocks and their wiring, for :func:`formation_blocks.formation_diagram`.

    Raises
    ------
    ValueError
        If ``kind`` is not registered.
    """
    known = GOVERNOR_KINDS.get(kind)
    if known is None:
        raise ValueError(
            f"correction = {kind!r} is not a known reference controller: choose one of "
            + ", ".join(repr(k) for k in GOVERNOR_KINDS)
        )
    if not correction:  # the pure PD (4.16) whatever the kind
        return ReferenceStage(
            "thesis", [_pure_pd(vehicle, controller, limits_velocity, solver, fleet)]
        )
    extra = {}
    if fleet:
        if "fleet" not in inspect.signature(known.build).parameters:
            raise ValueError(
                f"correction = {kind!r} does not take each vehicle's limits (its build has no "
                "fleet= keyword), but the vehicles differ in a limit constant: give its build "
                "a fleet argument, or pass fleet_limits=False to keep the fleet's corridor"
            )
        extra["fleet"] = fleet
    blocks, governed_by, exports = known.build(
        vehicle, controller, settings, limits_velocity, solver, shape, trajectory, **extra
    )
    return ReferenceStage(known.name, list(blocks), governed_by, list(exports))


def _pure_pd(quad_params, params, limits_velocity, solver, fleet=None):
    from formation_blocks.blocks.reference import reference_controller

    return reference_controller(
        quad_params, params, correction=False, limits_velocity=limits_velocity, solver=solver,
        fleet=fleet,
    )  # fmt: skip
