"""The parameter vector of a model: python-control's params pushed down to each leaf."""

from __future__ import annotations

import difflib

import control as ct
import numpy as np

from formation_blocks.core.block import SymbolicBlock, pack_params
from formation_blocks.core.ctcompat import current_params, update_params
from formation_blocks.core.diagram import scoped_names
from formation_blocks.core.params import check_param_values

__all__ = ["leaf_systems", "resolve_params", "declared_params"]


def leaf_systems(sys) -> list:
    """The leaf systems (no subsystems) of ``sys``, depth first, as python-control lists them.

    Parameters
    ----------
    sys : control.InputOutputSystem or Diagram
        Any system.

    Returns
    -------
    list
        The leaves, in the order of python-control's state vector.
    """
    from formation_blocks.core.diagram import Diagram

    if isinstance(sys, Diagram):
        return [leaf for b in sys.blocks for leaf in leaf_systems(b)]
    if isinstance(sys, ct.InterconnectedSystem):
        return [leaf for s in sys.syslist for leaf in leaf_systems(s)]
    return [sys]


def resolve_params(system, block: SymbolicBlock, params=None, cache: dict | None = None):
    """The parameter vector ``p`` of ``block`` for ``system`` and call-time ``params``.

    python-control's own ``_update_params`` pushes the values down
    (call time over interconnect over block, every ``params`` read now); ``p``
    stacks, leaf by leaf, the values of the names each CasADi-backed leaf
    declares. Plain ``ct.nlsys`` leaves read their updated dict when evaluated.
    A leaf inside the diagram's block ``vehicle3`` takes ``vehicle3.m`` before
    ``m`` at each level (:func:`~formation_blocks.core.diagram.scoped_names`).

    Parameters
    ----------
    system : control.InputOutputSystem or Diagram
        The system whose leaves ``block`` composes.
    block : SymbolicBlock
        Its CasADi definition.
    params : dict, optional
        Call-time params (python-control's).
    cache : dict, optional
        Lookups kept between calls on the same system.

    Returns
    -------
    numpy.ndarray or None
        The parameter vector, or None when the block has no parameters.
    """
    if params is not None and not isinstance(params, dict):
        raise TypeError(f"params must be a dict of name -> value, got {type(params).__name__}")
    cache = {} if cache is None else cache
    if params:
        _check_unfixed(system, params)
    if block.compiled:  # no leaf reads its dict when evaluated: look the values up directly
        if params:
            _check_declared(system, block, params, cache)
        P = _lookup_params(system, block, params, cache)
        if P is not None:
            return P
    update_params(system, params)
    leaves = cache.get("leaves")
    if leaves is None:
        found = leaf_systems(system)
        if len(found) != block.nleaves:
            raise RuntimeError(
                f"{system.name}: {len(found)} leaf systems but its CasADi definition has "
                f"{block.nleaves}; rebuild the model"
            )
        sizes = [sum(n for _, n in spec) for spec in block.param_spec]
        offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        leaves = [
            (leaf, spec, int(offsets[k]))
            for k, (leaf, spec) in enumerate(zip(found, block.param_spec, strict=True))
            if spec
        ]
        cache["leaves"] = leaves
    P = block.param_default.copy()
    for leaf, spec, pos in leaves:
        values = current_params(leaf)
        for key, size in spec:
            value = values.get(key)
            if value is not None:
                if size == 1 and type(value) is float:  # the common case, fast
                    P[pos] = value
                else:
                    P[pos : pos + size] = pack_params(
                        ((key, size),), values, np.zeros(size), leaf.name
                    )
            pos += size
    if not np.all(np.isfinite(P)):
        bad = sorted(
            {key for leaf, spec, _ in leaves for key, _ in spec
             if not np.all(np.isfinite(np.asarray(current_params(leaf).get(key, 0.0), float)))}
        )  # fmt: skip
        raise ValueError(f"{system.name}: parameters {bad} must be finite")
    for leaf, spec, _ in leaves:  # the rules of the parameter classes (kp > 0, m > 0, ...)
        if getattr(leaf, "_formation_blocks_checked", False):
            values = current_params(leaf)
            mine = {k: values[k] for k, _ in spec if k in values}
            seen = tuple(mine.items())
            if leaf.__dict__.get("_formation_blocks_passed") != seen:  # checked once per set
                check_param_values(mine, leaf.name)
                leaf._formation_blocks_passed = seen
    return P


def _leaf_chains(sys, above=()) -> list:
    """``(leaf, ancestors)`` for every leaf of ``sys`` in :func:`leaf_systems` order;
    ``ancestors`` from the outermost system down to the leaf's parent."""
    from formation_blocks.core.diagram import Diagram

    children = sys.blocks if isinstance(sys, Diagram) else getattr(sys, "syslist", None)
    if children is None or not isinstance(sys, Diagram | ct.InterconnectedSystem):
        return [(sys, above)]
    return [chain for s in children for chain in _leaf_chains(s, (*above, sys))]


def _check_unfixed(system, params: dict) -> None:
    """Refuse call-time names whose values a Diagram's build read (``info["fixed_params"]``).

    Such a name is still read by some block, but the parts built from its value
    (a correction's corridor, a governor's plan, a fault's schedule) do not follow
    it: the run would mix two values. ``formation_blocks.run`` builds a model per
    value instead; a direct call is refused, naming the build argument to use.
    """
    fixed = getattr(system, "info", None)
    fixed = fixed.get("fixed_params") if isinstance(fixed, dict) else None
    hit = sorted(k for k in params if fixed and k in fixed)
    if not hit:
        return
    limits = all(k.startswith("vehicle") and "." in k for k in hit)
    if limits and not system.info.get("fleet_limits", True):
        fix = ("build it with formation_diagram(..., fleet_limits=True) so that the correction "
               "reads each vehicle's own limit constants")  # fmt: skip
    else:
        fix = "build the model with " + ", ".join(dict.fromkeys(_build_argument(k) for k in hit))
    raise ValueError(
        f"{system.name}: params {hit}: this model's build read "
        f"{'its value' if len(hit) == 1 else 'their values'} (diagram.info['fixed_params']), "
        f"so a call-time value would change some blocks and not others; {fix}"
    )


def _build_argument(name: str) -> str:
    """The formation_diagram argument that builds a model with param ``name``'s value."""
    scope, _, field = name.rpartition(".")
    if scope.startswith("vehicle") and scope[7:].isdigit():
        return f"vehicle_params={{{scope[7:]}: {{{field!r}: value}}}}"
    if name.startswith("r_rel_"):
        return "shape=..."
    if name.startswith("trajectory") or "scale" in name:
        return "trajectory=..."
    return f"vehicle=QuadrotorParams({name}=value)"


def _check_declared(system, block: SymbolicBlock, params: dict, cache: dict) -> None:
    """Refuse call-time names that no block reads (python-control would pass them unread).

    Every leaf of a compiled model declares the names it reads (``sys.params``,
    or what tracing a plain ``ct.nlsys`` recorded), so a name outside them
    cannot change the result; a misspelt ``kp`` would otherwise be ignored
    without a word.
    """
    declared = cache.get("declared")
    if declared is None:
        declared = cache["declared"] = declared_params(system, block)
    unknown = [k for k in params if k not in declared]
    if unknown:
        near = {k: difflib.get_close_matches(str(k), declared, n=1) for k in unknown}
        hints = "; ".join(f"{k!r}" + (f" (did you mean {m[0]!r}?)" if m else "")
                          for k, m in near.items())  # fmt: skip
        raise ValueError(
            f"{system.name}: params {hints}: no block of this model reads "
            f"{'it' if len(unknown) == 1 else 'them'}, so the value would be ignored. "
            f"The model's parameters: {', '.join(sorted(declared)) or 'none'}"
        )


def declared_params(system, block: SymbolicBlock | None = None) -> frozenset[str]:
    """Every name a call-time ``params`` dict may give ``system``: what its blocks read.

    The names each leaf declares, and each under its block's scope
    (``vehicle3.m`` for the ``m`` of a leaf inside the diagram's block
    ``vehicle3``; :func:`~formation_blocks.core.diagram.scoped_names`).

    Parameters
    ----------
    system : Diagram or control.InputOutputSystem
        The model.
    block : SymbolicBlock, optional
        Its CasADi definition; without it the leaves' own ``params`` are read.

    Returns
    -------
    frozenset of str
    """
    chains = _leaf_chains(system)
    if block is not None and len(chains) == block.nleaves:
        specs = [[k for k, _ in spec] for spec in block.param_spec]
    else:
        specs = [list(leaf.params) for leaf, _ in chains]
    names = set()
    for (leaf, ancestors), keys in zip(chains, specs, strict=True):
        scope = _scope(leaf, ancestors)
        for key in keys:
            names.update(scoped_names(key, scope))
    return frozenset(names)


def _scope(leaf, ancestors) -> str:
    """The name of the top system's block that holds ``leaf`` (the leaf's own at the top)."""
    return ancestors[1].name if len(ancestors) > 1 else leaf.name


def _lookup_params(system, block: SymbolicBlock, params, cache: dict) -> np.ndarray | None:
    """``p`` as python-control's push would give it, without pushing.

    ``_update_params`` copies, for every leaf, the merged dicts of all its
    ancestors: n blocks each receiving the Diagram's n-entry dict is O(n^2)
    (a fifth of a warm n = 1000 run). The value a leaf sees for a name is the
    first found in: the call-time ``params``, the outermost system's
    ``params``, ..., the leaf's parent's, the leaf's own (python-control's
    precedence). Every dict is read now. None for a non-finite value (the
    caller then takes the general path, which names every bad parameter).
    """
    chains = cache.get("chains")
    if chains is None:
        found = _leaf_chains(system)
        if len(found) != block.nleaves:
            return None
        sizes = [sum(n for _, n in spec) for spec in block.param_spec]
        offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        chains = [
            (leaf, ancestors, spec, int(offsets[k]),
             [scoped_names(key, _scope(leaf, ancestors)) for key, _ in spec])
            for k, ((leaf, ancestors), spec) in enumerate(
                zip(found, block.param_spec, strict=True)
            )
            if spec
        ]  # fmt: skip
        cache["chains"] = chains
    P = block.param_default.copy()
    call = params or {}
    checks = []
    for leaf, ancestors, spec, pos, names in chains:
        dicts = [d for d in (call, *(a.params for a in ancestors), leaf.params) if d]
        mine = None
        if len(dicts) == 1 and dicts[0] is leaf.params:  # only the leaf's own dict holds values
            d = dicts[0]
            mine = {key: d[key] for key, _ in spec if key in d}
            values = list(mine.values())
            if len(mine) == len(spec) and all(type(v) is float for v in values):
                if all(size == 1 for _, size in spec):
                    P[pos : pos + len(values)] = values  # one numpy write for the leaf
                else:
                    mine = None
            else:
                mine = None
        if mine is None:  # per level, the scoped name first (core.diagram.scoped_names)
            mine = {}
            for (key, size), (scoped, plain) in zip(spec, names, strict=True):
                for d in dicts:
                    found = scoped if scoped in d else plain if plain in d else None
                    if found is not None:
                        value = mine[key] = d[found]
                        if size == 1 and type(value) is float:
                            P[pos] = value
                        else:
                            P[pos : pos + size] = pack_params(
                                ((found, size),), d, P[pos : pos + size], leaf.name
                            )
                        break
                pos += size
        if getattr(leaf, "_formation_blocks_checked", False):
            checks.append((leaf, mine))
    if not np.all(np.isfinite(P)):
        return None  # the general path names every bad parameter
    for leaf, mine in checks:  # the parameter classes' rules (kp > 0, ...)
        seen = tuple(mine.items())
        if leaf.__dict__.get("_formation_blocks_passed") != seen:  # checked once per set
            _check_once(mine, seen, leaf.name)
            leaf._formation_blocks_passed = seen
    return P


_PASSED: dict = {}
"""Value sets that passed :func:`check_param_values` (1000 identical vehicles: one check)."""


def _check_once(values: dict, seen: tuple, label: str) -> None:
    try:
        if seen in _PASSED:
            return
    except TypeError:  # an array value: not hashable, check it every time
        check_param_values(values, label)
        return
    check_param_values(values, label)
    if len(_PASSED) > 4096:
        _PASSED.clear()
    _PASSED[seen] = True
