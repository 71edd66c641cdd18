"""Every public function and class documents its interface in numpydoc form.

In the way of python-control's ``docstrings_test.py``: the docstring of each public
function names every parameter of its signature under ``Parameters`` and has a
``Returns`` (or ``Yields``) section when the function returns a value; each
public class documents its constructor's parameters under ``Parameters`` or
``Attributes``, or -- the project's style for frozen settings, one line per
constant with its unit and source -- by a docstring right under the field,
which Sphinx's autodoc shows as well (or, for the scenario schema, by the
field's pydantic ``description``). "Public" means listed in a library module's ``__all__`` (or, for
a module without one, a name without a leading underscore defined there).
The doctests themselves run with the suite (``--doctest-modules`` in pyproject).
"""

from __future__ import annotations

import ast
import enum
import importlib
import inspect
import pkgutil
import textwrap

import pytest
from numpydoc.docscrape import NumpyDocString

import formation_blocks
from formation_blocks.scenario.model import attribute_docstrings

# Gaps listed strictly: a fix makes the test XPASS and fail, so the entry must then be removed.
KNOWN_GAPS: set[str] = set()
"""Public objects still without numpydoc sections (strict xfails: the list can only shrink)."""


# the studies' modules that are library code for the docs (the others are commands)
EXTRA_MODULES = ("analysis.diagrams",)


def _module_names():
    """Every public module of the package, subpackages included (``diagram_view.drawing``)."""
    prefix = "formation_blocks."
    for info in pkgutil.walk_packages(formation_blocks.__path__, prefix):
        name = info.name.removeprefix(prefix)
        studies = name.split(".")[0] == "analysis"  # commands; the library part is listed below
        generated = name.startswith("engine.codegen")  # the engine's C generators: internal
        if not studies and not generated and not any(p.startswith("_") for p in name.split(".")):
            yield name
    yield from EXTRA_MODULES


def _public_objects():
    for module_name in _module_names():
        module = importlib.import_module(f"formation_blocks.{module_name}")
        names = getattr(module, "__all__", None)
        if names is None:
            names = [n for n in vars(module) if not n.startswith("_")]
        for name in names:
            obj = getattr(module, name)
            if (
                inspect.isfunction(obj) or inspect.isclass(obj)
            ) and obj.__module__ == module.__name__:
                ident = f"{module_name}.{name}"
                marks = [pytest.mark.xfail(strict=True, reason="documentation gap")] * (
                    ident in KNOWN_GAPS
                )
                yield pytest.param(obj, id=ident, marks=marks)


PUBLIC = list(_public_objects())


def _documented(doc: NumpyDocString, *sections: str) -> set[str]:
    names: set[str] = set()
    for section in sections:
        for param in doc[section]:
            for name in param.name.split(","):
                names.add(name.strip().lstrip("*"))
    return names


def _signature_names(sig: inspect.Signature) -> list[str]:
    return [
        p.name for p in sig.parameters.values() if p.name not in ("self", "cls")
        and not p.name.startswith("_")
    ]  # fmt: skip


def _field_docstrings(cls) -> set[str]:
    """Fields documented beside their definition: attribute docstrings or schema descriptions."""
    described = {n for n, f in getattr(cls, "__pydantic_fields__", {}).items() if f.description}
    return set(attribute_docstrings(cls)) | described


def _returns_value(fn) -> bool:
    annotation = inspect.signature(fn).return_annotation
    if annotation is not inspect.Signature.empty:
        return annotation not in (None, "None")
    tree = ast.parse(textwrap.dedent(inspect.getsource(fn)))
    body = tree.body[0]
    nested = (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda, ast.ClassDef)

    def walk(node):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, nested):
                continue
            if isinstance(child, ast.Return) and child.value is not None:
                return True
            if walk(child):
                return True
        return False

    return walk(body)


def test_the_public_api_is_found():
    names = {p.id for p in PUBLIC}
    assert {
        "formation.formation_system",
        "engine.model.simulate",
        "blocks.graph.CommunicationGraph",
    } <= names
    assert {
        "viz.diagram_view.drawing.block_diagram",
        "analysis.diagrams.save_thesis_diagrams",
    } <= names
    assert len(PUBLIC) > 60


@pytest.mark.parametrize("obj", PUBLIC)
def test_numpydoc_sections(obj):
    assert obj.__doc__, f"{obj.__qualname__} has no docstring"
    doc = NumpyDocString(inspect.getdoc(obj))
    if inspect.isclass(obj):
        if issubclass(obj, enum.Enum | BaseException):
            return  # members / the message are the interface
        wanted = _signature_names(inspect.signature(obj))
        known = _documented(doc, "Parameters", "Attributes") | _field_docstrings(obj)
        missing = [n for n in wanted if n not in known]
        assert not missing, f"{obj.__qualname__}: Parameters/Attributes lack {missing}"
        return
    sig = inspect.signature(obj)
    assert not any(p.kind is p.VAR_POSITIONAL for p in sig.parameters.values()) or _documented(
        doc, "Parameters"
    ), f"{obj.__qualname__}(*args) hides its signature"
    wanted = _signature_names(sig)
    if wanted:
        missing = [
            n for n in wanted if n not in _documented(doc, "Parameters", "Other Parameters")
        ]
        assert not missing, f"{obj.__qualname__}: Parameters section lacks {missing}"
    if _returns_value(obj):
        assert doc["Returns"] or doc["Yields"], f"{obj.__qualname__}: no Returns section"


def test_formation_system_has_a_real_signature():
    sig = inspect.signature(formation_blocks.formation_system)
    kinds = {p.kind for p in sig.parameters.values()}
    assert inspect.Parameter.VAR_POSITIONAL not in kinds
    assert "correction" in sig.parameters and "n" in sig.parameters
