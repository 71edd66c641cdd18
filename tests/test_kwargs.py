"""No public function swallows a misspelled keyword (python-control's ``kwargs_test.py``).

Every public function or method of the library that takes ``**kwargs`` is found
by walking the package; each is called with a keyword no function knows and
must refuse it with a ``TypeError`` naming it. A function whose keywords are
free by design (a table of settings) is listed in :data:`FREE` with the reason;
one the walk finds that is in neither table fails the test, so a new ``**kwargs``
is checked from the day it is written.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import numpy as np
import pytest

import formation_blocks as fb

BAD = "no_such_keyword_xyz"

FREE = {
    "core.conventions.summary_entry": "the settings of a run, written into its summary as given",
    "core.conventions.conventions_summary": "entries by erratum id, each a table of settings",
}
"""Public functions whose ``**kwargs`` are data, not options."""


def _graph():
    return fb.CommunicationGraph.erdos_renyi_tree(4, rng=1)


CALLS = {
    "run.run_formation": lambda **kw: fb.run_formation(duration=0.5, **kw),
    "engine.model.simulate": lambda **kw: fb.simulate(
        fb.quadrotor(), np.linspace(0, 0.1, 3), **kw
    ),
    "engine.model.linearize": lambda **kw: fb.linearize(fb.quadrotor(), np.zeros(12), **kw),
    "core.linearization.linearize": lambda **kw: __import__(
        "formation_blocks.core.linearization", fromlist=["linearize"]
    ).linearize(fb.quadrotor(), np.zeros(12), **kw),
    "core.diagram.Diagram.interconnect": lambda **kw: fb.formation_diagram().interconnect(**kw),
    "network.model.NetworkModel.with_": lambda **kw: fb.NetworkModel().with_(**kw),
    "scenario.model.Scenario.with_run": lambda **kw: (
        __import__("formation_blocks.scenario", fromlist=["load_scenario"])
        .load_scenario("thesis")
        .with_run(**kw)
    ),
    "viz.style.slide_style": lambda **kw: fb.slide_style(**kw),
    "viz.style.use_slide_style": lambda **kw: fb.use_slide_style(**kw),
    "viz.diagram_view.drawing.BlockDiagramFigure.save": lambda **kw: fb.block_diagram(
        fb.closed_loop_vehicle()
    ).save("/tmp/fb-kwargs-test.svg", **kw),
    "blocks.reference.reference_controller_structure": lambda **kw: __import__(
        "formation_blocks.blocks.reference", fromlist=["x"]
    ).reference_controller_structure(**kw),
}
"""How to call each function that takes ``**kwargs``, with the extra keywords last."""


def _public_with_kwargs():
    found = set()
    for info in pkgutil.walk_packages(fb.__path__, "formation_blocks."):
        name = info.name.removeprefix("formation_blocks.")
        if name.split(".")[0] == "analysis" or any(p.startswith("_") for p in name.split(".")):
            continue
        module = importlib.import_module(info.name)
        for attr, obj in vars(module).items():
            if attr.startswith("_") or getattr(obj, "__module__", None) != module.__name__:
                continue
            members = [(attr, obj)]
            if inspect.isclass(obj):
                members = [
                    (f"{attr}.{m}", f)
                    for m, f in vars(obj).items()
                    if not m.startswith("_") and inspect.isfunction(f)
                ]
            for qual, fn in members:
                if not inspect.isfunction(fn):
                    continue
                params = inspect.signature(fn).parameters.values()
                if any(p.kind is p.VAR_KEYWORD for p in params):
                    found.add(f"{name}.{qual}")
    return found


FOUND = _public_with_kwargs()


def test_every_kwargs_function_is_checked_or_free():
    unknown = sorted(FOUND - set(CALLS) - set(FREE))
    assert not unknown, f"add these to CALLS (or FREE, with the reason): {unknown}"
    assert not (set(CALLS) | set(FREE)) - FOUND, "stale entries"


@pytest.mark.parametrize("qual", sorted(CALLS))
def test_a_misspelled_keyword_is_refused(qual):
    """A TypeError as Python gives, or the library's ValueError naming the key and the fix."""
    with pytest.raises((TypeError, ValueError), match=BAD):
        CALLS[qual](**{BAD: 1})


def test_formation_system_takes_exactly_the_formation_arguments():
    with pytest.raises(TypeError, match=BAD):
        fb.formation_system(**{BAD: 1})


def test_the_reference_controller_internals_refuse_a_misspelled_keyword():
    from formation_blocks.blocks.reference import reference_controller_internals

    with pytest.raises(TypeError, match="limit_velocity"):
        reference_controller_internals(limit_velocity="zero")
