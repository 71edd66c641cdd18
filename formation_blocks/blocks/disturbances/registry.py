"""The registry of disturbance kinds: a kind is one module that registers itself.

A kind is a settings dataclass (frozen; each field's default, ``metadata["doc"]``,
``"unit"`` and range ``"ge"``/``"gt"``/``"le"`` written once, there) whose
``block(i, name)`` gives vehicle i's source block, and the vehicle disturbance
inputs it drives (a name of :data:`~formation_blocks.blocks.vehicle.VEHICLE_DISTURBANCES`).
The scenario file's table ``[<kind>]``, its keys, the generated key reference and
the sweeps follow from the registration; nothing else is edited
(``docs/add_a_block.md``, "A disturbance of your own").
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from formation_blocks.blocks.vehicle import VEHICLE_DISTURBANCES

__all__ = ["DisturbanceKind", "DISTURBANCE_KINDS", "register_disturbance"]


@dataclass(frozen=True)
class DisturbanceKind:
    """One kind of disturbance source, as the scenario file and the formation see it.

    Parameters
    ----------
    name : str
        The scenario table, ``[name]`` (a lower-case identifier).
    settings : type
        A frozen dataclass with a ``block(i, name)`` method returning vehicle i's
        source block, whose outputs are the inputs ``drives`` names.
    drives : str
        The vehicle disturbance inputs it drives (a key of ``VEHICLE_DISTURBANCES``).
    description : str
        One paragraph for the key reference: what the table does.
    quadrotors_only : bool
        Whether it acts on quadrotors only (a ground robot in the fleet is refused).
    """

    name: str
    settings: type
    drives: str
    description: str
    quadrotors_only: bool = True

    def __post_init__(self) -> None:
        if not (self.name.isidentifier() and self.name == self.name.lower()):
            raise ValueError(f"disturbance name {self.name!r}: use a lower-case identifier")
        if not dataclasses.is_dataclass(self.settings) or not callable(
            getattr(self.settings, "block", None)
        ):
            raise TypeError(
                f"disturbance {self.name!r}: settings must be a dataclass with a "
                "block(i, name) method giving vehicle i's source block"
            )
        if self.drives not in VEHICLE_DISTURBANCES:
            raise ValueError(
                f"disturbance {self.name!r} drives {self.drives!r}: the vehicle's disturbance "
                f"inputs are {sorted(VEHICLE_DISTURBANCES)} (VEHICLE_DISTURBANCES)"
            )


DISTURBANCE_KINDS: dict[str, DisturbanceKind] = {}
"""Every registered kind by name, in registration order (``wind`` first)."""


def register_disturbance(kind: DisturbanceKind, replace: bool = False) -> DisturbanceKind:
    """Add ``kind`` to :data:`DISTURBANCE_KINDS`; its scenario table follows.

    Parameters
    ----------
    kind : DisturbanceKind
        The kind.
    replace : bool
        Allow a kind of the same name to be replaced.

    Returns
    -------
    DisturbanceKind
        ``kind``.
    """
    if not isinstance(kind, DisturbanceKind):
        raise TypeError(f"register a DisturbanceKind, not {type(kind).__name__}")
    if kind.name in DISTURBANCE_KINDS and not replace:
        raise ValueError(
            f"a disturbance {kind.name!r} is registered already: pass replace=True to replace it"
        )
    DISTURBANCE_KINDS[kind.name] = kind
    return kind
