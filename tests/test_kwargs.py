"""No public function swallows a misspelled keyword (python-control's ``kwargs_test.py``).

Every public function or method of the library that takes ``**kwargs`` is found
by walking the package; each is called with a keyword no function knows and
must refuse it with a ``TypeError`` naming it. A function whose keywords are
free by design (a table of settings) is listed in :data:`FREE` with the reason;
one the walk finds that is in neither table fails the test, so a new ``**kwargs``
is checked from the day it is written.

A function with a renamed keyword (:func:`formation_blocks.core.renames.renamed_keywords`)
is a ``**kwargs`` wrapper around the real one: each is called with its old
keyword and a misspelled one, and must warn naming the new keyword and still
refuse the misspelling.
"""

from __future__ import annotations

import functools
import importlib
import inspect
import pkgutil
import types
import warnings

import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks.core.renames import RENAMED, renamed_keywords

BAD = "no_such_keyword_xyz"

FREE = {
    "core.conventions.summary_entry": "the settings of a run, written into its summary as given",
    "core.conventions.conventions_summary": "entries by erratum id, each a table of settings",
    "core.renames.renamed_keywords": "old keyword -> new keyword: a table of renames",
}
"""Public functions whose ``**kwargs`` are data, not options."""


def _graph():
    return fb.CommunicationGraph.erdos_renyi_tree(4, rng=1)


CALLS = {
    "run.run_formation": lambda **kw: fb.run_formation(duration=0.5, **kw),
    "engine.model.simulate": lambda **kw: fb.simulate(
        fb.quadrotor(), np.linspace(0, 0.1, 3), **kw
    ),
    "engine.model.compile_model": lambda **kw: fb.compile_model(fb.quadrotor(), **kw),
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


def _kwargs_functions(module) -> dict:
    """``{qualname: function}`` of the public functions and methods of ``module`` that take
    ``**kwargs``, in their own signature or in the one a wrapper shows (``__wrapped__``)."""
    found = {}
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
            for follow in (True, False):
                params = inspect.signature(fn, follow_wrapped=follow).parameters.values()
                if any(p.kind is p.VAR_KEYWORD for p in params):
                    found[qual] = fn
    return found


def _public_with_kwargs():
    found = {}
    for info in pkgutil.walk_packages(fb.__path__, "formation_blocks."):
        name = info.name.removeprefix("formation_blocks.")
        if name.split(".")[0] == "analysis" or any(p.startswith("_") for p in name.split(".")):
            continue
        module = importlib.import_module(info.name)
        found |= {f"{name}.{q}": fn for q, fn in _kwargs_functions(module).items()}
    return found


FOUND = _public_with_kwargs()
WRAPPED = {qual: fn for qual, fn in FOUND.items() if f"formation_blocks.{qual}" in RENAMED}
"""The renamed-keyword wrappers: checked by their old keywords, not by :data:`CALLS`."""


def test_every_kwargs_function_is_checked_or_free():
    unknown = sorted(set(FOUND) - set(CALLS) - set(FREE) - set(WRAPPED))
    assert not unknown, f"add these to CALLS (or FREE, with the reason): {unknown}"
    assert not (set(CALLS) | set(FREE)) - set(FOUND), "stale entries"
    public = {
        q
        for q in RENAMED
        if q.startswith("formation_blocks.")
        and not q.startswith("formation_blocks.analysis.")  # the studies are not walked
        and not q.split(".")[-1].startswith("_")
    }
    assert {f"formation_blocks.{q}" for q in WRAPPED} == public, "a wrapper the walk missed"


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


def _refuses(call) -> bool:
    """Whether ``call(**{BAD: 1})`` raises a TypeError or ValueError naming ``BAD``."""
    try:
        call(**{BAD: 1})
    except (TypeError, ValueError) as err:
        return BAD in str(err)
    return False


@pytest.mark.parametrize("qual", sorted(WRAPPED))
def test_an_old_keyword_warns_and_a_misspelled_one_is_still_refused(qual):
    """The old spelling reaches the new keyword (it warns naming it); the sink forwards the rest."""
    fn = WRAPPED[qual]
    for old, new in RENAMED[f"formation_blocks.{qual}"].items():
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            assert _refuses(functools.partial(fn, **{old: None}))
        messages = [str(w.message) for w in caught if w.category is DeprecationWarning]
        assert messages == [f"{fn.__name__}() keyword {old}= is now {new}=; {old}= is "
                            "deprecated and will be removed"]  # fmt: skip
        assert _refuses(fn), "without the old keyword too"


def test_the_checks_can_fail():
    """A sink that swallows keywords is found by the walk and fails the check."""

    def sink(**kwargs):
        return kwargs

    @renamed_keywords(params="vehicle")
    def renamed(vehicle=None, **kwargs):
        return vehicle

    module = types.ModuleType("toy")
    module.sink, module.renamed = sink, renamed
    sink.__module__ = renamed.__module__ = "toy"
    assert set(_kwargs_functions(module)) == {"sink", "renamed"}
    assert not _refuses(sink)
    with pytest.warns(DeprecationWarning, match="params= is now vehicle="):
        assert not _refuses(lambda **kw: renamed(params=1, **kw))
