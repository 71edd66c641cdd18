"""Put a block on a named signal of a wiring, without copying the wiring.

A closed loop built with ``ct.interconnect`` is a list of blocks and a list of
connections ``[destination, source]``. :func:`insert_blocks` takes such a
wiring and a mapping ``{signal: block}``: every connection that read the
signal now reads the block's output, and the block reads the signal. A thrust
lag between the altitude controller and the rotors is then one line
(``closed_loop_vehicle(insert={"f_t": lag})``) instead of a copy of Figure 3.4.

Nothing here knows about quadrotors: the caller names its signals (a mapping
from a public name to the ``"block.signal"`` outputs it stands for).
"""

from __future__ import annotations

from collections.abc import Mapping

from formation_blocks.core.block import _shallow_copy
from formation_blocks.core.ctcompat import current_params, set_params

__all__ = ["insert_blocks"]


def _own_copy(block):
    """``block`` as a new system with its own params dicts (one per vehicle)."""
    new = _shallow_copy(block)
    set_params(new, block.params, current_params(block))
    return new


def insert_blocks(
    blocks: list,
    connections: list,
    insert: Mapping | None,
    signals: Mapping[str, tuple[str, ...]],
    owner: str = "system",
) -> tuple[list, list]:
    """Blocks and connections with each block of ``insert`` on its signal.

    Parameters
    ----------
    blocks : list of control.InputOutputSystem
        The wiring's blocks, as ``ct.interconnect`` takes them.
    connections : list of list of str
        Its connections ``[destination, source, ...]`` (``"block.signal"``
        strings).
    insert : mapping, optional
        ``{signal: block}``: ``signal`` is a key of ``signals``; ``block`` a
        python-control system whose inputs and outputs are as many as the
        signal's width (its inputs read the signal in order, its outputs
        replace it in order). Each block is copied, so one block object may be
        given to every vehicle of a fleet. Its name must be new in the wiring.
    signals : mapping of str to tuple of str
        The named signals that may be given a block: each name and the
        ``"block.signal"`` outputs it stands for (its width is their count).
    owner : str, optional
        Name of the system being wired, for error messages.

    Returns
    -------
    blocks, connections : list
        New lists (the arguments are not changed). The wiring's own outputs
        (``outlist``) are left as they were: they still read the original
        signals.

    Raises
    ------
    ValueError
        If a signal is not a key of ``signals`` (the message lists them), a
        block's input or output count differs from the signal's width, two
        keys share a signal, or a block's name is taken.
    TypeError
        If a value is not a python-control system.
    """
    blocks, connections = list(blocks), [list(c) for c in connections]
    if not insert:
        return blocks, connections
    if not isinstance(insert, Mapping):
        raise TypeError(
            f"{owner}: insert must be a dict {{signal: block}}, got {type(insert).__name__}"
        )
    taken = {b.name for b in blocks}
    claimed: dict[str, str] = {}
    for key, block in insert.items():
        if key not in signals:
            raise ValueError(
                f"{owner}: insert has no signal {key!r}; its signals are " + ", ".join(signals)
            )
        if not hasattr(block, "ninputs") or not hasattr(block, "output_labels"):
            raise TypeError(
                f"{owner}: insert[{key!r}] must be a python-control system, "
                f"got {type(block).__name__}"
            )
        sources = tuple(signals[key])
        width = len(sources)
        if block.ninputs != width or block.noutputs != width:
            raise ValueError(
                f"{owner}: insert[{key!r}] = {block.name!r} has {block.ninputs} inputs and "
                f"{block.noutputs} outputs; signal {key!r} ({', '.join(sources)}) is "
                f"{width} wide, so the block needs {width} of each"
            )
        if block.name in taken:
            raise ValueError(
                f"{owner}: insert[{key!r}] is named {block.name!r}, which the wiring has "
                f"already ({', '.join(sorted(taken))}); give the block another name"
            )
        for src in sources:
            if src in claimed:
                raise ValueError(
                    f"{owner}: insert[{key!r}] and insert[{claimed[src]!r}] both sit on "
                    f"{src}; put one block there (wire two in a row with ct.interconnect)"
                )
            claimed[src] = key
        taken.add(block.name)
        block = _own_copy(block)
        replace = {
            src: f"{block.name}.{out}"
            for src, out in zip(sources, block.output_labels, strict=True)
        }
        for conn in connections:
            conn[1:] = [replace.get(s, s) if isinstance(s, str) else s for s in conn[1:]]
        connections += [
            [f"{block.name}.{inp}", src]
            for src, inp in zip(sources, block.input_labels, strict=True)
        ]
        blocks.append(block)
    return blocks, connections
