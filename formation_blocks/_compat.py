"""The module paths of the flat layout, kept importable: ``formation_blocks.vehicle_model``
is ``formation_blocks.blocks.vehicle``, and so on (``docs/development/layout.md``).

The public API is ``formation_blocks.*`` and does not change; these aliases only
keep old ``import formation_blocks.X`` lines and documentation links working. An
aliased import warns once with :class:`DeprecationWarning` naming the new path.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import warnings

MOVED = {
    "_symbolic": "core.block",
    "_compose": "core.compose",
    "diagram": "core.diagram",
    "linearization": "core.linearization",
    "rotations": "core.rotations",
    "_tables": "core.tables",
    "conventions": "core.conventions",
    "_simd": "engine.codegen.simd",
    "_cstep": "engine.codegen.cstep",
    "_gc": "engine.nogc",
    "_memory": "engine.memory",
    "params": "blocks.params",
    "vehicle_model": "blocks.vehicle",
    "vehicle_control": "blocks.control",
    "trajectory": "blocks.trajectory",
    "shapes": "blocks.shapes",
    "graph": "blocks.graph",
    "consensus": "blocks.consensus",
    "reference_control": "blocks.reference",
    "governors": "blocks.governors",
    "wind": "blocks.disturbances.wind",
    "faults": "network.faults",
    "delay_margin": "network.delay_margin",
    "experiment": "run",
    "animation": "viz.animation",
    "figure_style": "viz.style",
    "diagram_view": "viz.diagram_view",
}
"""Old module (under ``formation_blocks``) -> its module in the layered layout."""

_PREFIX = "formation_blocks."


def new_name(fullname: str) -> str | None:
    """The layered module path of an old ``formation_blocks.X[.Y]`` path, or None."""
    if not fullname.startswith(_PREFIX):
        return None
    head, dot, rest = fullname[len(_PREFIX) :].partition(".")
    if head not in MOVED:
        return None
    return _PREFIX + MOVED[head] + dot + rest


class _Alias(importlib.abc.Loader):
    def __init__(self, target: str):
        self.target = target

    def create_module(self, spec):
        return importlib.import_module(self.target)

    def exec_module(self, module) -> None:
        pass


class _Finder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname, path=None, target=None):
        new = new_name(fullname)
        if new is None:
            return None
        warnings.warn(
            f"{fullname} is now {new}: import it from there (or use formation_blocks.*)",
            DeprecationWarning,
            stacklevel=3,
        )
        return importlib.util.spec_from_loader(fullname, _Alias(new))


def moved_module(package: str, name: str):
    """The module an old attribute ``fb.<name>`` named (warning), or AttributeError.

    Parameters
    ----------
    package : str
        ``"formation_blocks"``.
    name : str
        The attribute asked for.

    Returns
    -------
    module
    """
    if name not in MOVED:
        raise AttributeError(f"module {package!r} has no attribute {name!r}")
    new = f"{package}.{MOVED[name]}"
    warnings.warn(
        f"{package}.{name} is now {new}: import it from there (or use formation_blocks.*)",
        DeprecationWarning,
        stacklevel=3,
    )
    return importlib.import_module(new)


def install() -> None:
    """Put the alias finder on ``sys.meta_path`` (once)."""
    if not any(isinstance(f, _Finder) for f in sys.meta_path):
        sys.meta_path.insert(0, _Finder())  # before the path finder: no second copy of a module
