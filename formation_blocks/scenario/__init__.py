"""Scenario files: one formation run described in TOML (``formation-blocks simulate``).

A scenario file says which formation to fly and how to simulate it. Every
table and every key is optional: an empty file is the thesis Chapter 5 run
with reference correction (6 vehicles, line formation, thesis tree, trajectory
(5.5)-(5.10), 12 s, Tables 5.2-5.3, ideal links).

The format is defined once, as a schema: one frozen pydantic dataclass per table
(:class:`RunSettings`, :class:`FormationSettings`, :class:`GraphSettings`,
:class:`LinksSettings`, :class:`TrajectorySettings`, :class:`CorrectionSettings`,
``WindTable``), unknown keys forbidden, choices as ``Literal`` types, each key with its
type, range, default and a one-line description; tables ``[vehicle]``, ``[gains]`` and
the weights in ``[correction]`` are the library's own parameter dataclasses (Tables
5.2-5.3). The key reference in ``docs/scenarios.md`` is generated from this schema
(:func:`key_reference`; ``python -m formation_blocks.scenario --docs`` rewrites it, and
a test checks it is current).

The schema checks what one key can say about itself (type, range, choice, a
key that belongs to another choice); :class:`Scenario` checks what the tables
say together (sizes, periods); everything else -- a graph not reachable from
the virtual leader, two vehicles at one place, overlapping trajectory
segments, a thrust too small to hover -- is checked by the library object
itself, and its message is reported under the key it concerns.

Errors
    Every mistake raises :class:`ScenarioError` naming the full dotted key and
    the problem. Array entries are numbered from 1, as vehicles are:
    ``formation.positions[3]`` is vehicle 3, ``trajectory.segments[1]`` the
    first segment.

Modules
    ``errors`` (:class:`ScenarioError`), ``schema`` (the machinery: keys, strict
    types, pydantic's errors as dotted keys), ``tables`` (the tables and
    :data:`TABLES`), ``vehicles`` (the per-vehicle tables), ``model`` (:class:`Scenario`,
    :func:`load_scenario`), ``docs``
    (the key reference) and ``files`` (the shipped scenarios). Every public name is
    importable from ``formation_blocks.scenario`` and ``formation_blocks.scenario.model``.

Examples
--------
>>> from formation_blocks.scenario import Scenario
>>> s = Scenario.from_dict({"formation": {"shape": "circle", "radius": 3.0}})
>>> s.n, s.formation.shape, s.links.mode
(6, 'circle', 'ideal')
>>> Scenario.from_dict({"formation": {"n": "six"}})
Traceback (most recent call last):
...
formation_blocks.scenario.errors.ScenarioError: formation.n: expected an integer, got 'six'
>>> try:
...     Scenario.from_dict({"graph": {"sed": 3}})
... except ValueError as err:
...     print(err)
graph.sed: unknown key; known keys: kind, seed, p, edges, vl_links
"""

from formation_blocks.scenario import model as _model
from formation_blocks.scenario.model import *  # noqa: F403  the public names of the model

__all__ = list(_model.__all__)


def __getattr__(name: str):
    """``LinkSettings``, the old name of :class:`LinksSettings` (deprecated: it was also
    the name of :class:`formation_blocks.network.LinkSettings`)."""
    if name == "LinkSettings":
        import warnings

        warnings.warn(
            "formation_blocks.scenario.LinkSettings is now LinksSettings (the [links] table); "
            "formation_blocks.LinkSettings is the network's per-link settings",
            DeprecationWarning,
            stacklevel=2,
        )
        return _model.LinksSettings
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
