"""The generator of the hostile suite follows the schema: a new key brings its own cases,
and every value it generates is one the key really refuses."""

from __future__ import annotations

from typing import Annotated, Literal

import pytest
from pydantic import Field

from formation_blocks.scenario import ScenarioError
from formation_blocks.scenario.schema import Flag, Integer, Number, _key, _schema

from .hostile_schema import schema_cases


def _toy(extra: bool):
    """A toy scenario table; with ``extra`` one more key, ``gain`` in (0, 5]."""
    namespace = {
        "__annotations__": {
            "speed": Annotated[Number, Field(ge=0)],
            "count": Annotated[Integer, Field(ge=1)],
            "shape": Literal["round", "square"],
            "on": Flag,
        },
        "speed": _key(1.0, "A speed.", unit="m/s"),
        "count": _key(2, "A count."),
        "shape": _key("round", "A shape."),
        "on": _key(True, "A switch."),
    }
    if extra:
        namespace["__annotations__"]["gain"] = Annotated[Number, Field(gt=0, le=5)]
        namespace["gain"] = _key(1.0, "A gain.")
    return _schema("toy")(type("ToyTable" if extra else "SmallToyTable", (), namespace))


def test_a_new_key_adds_its_cases():
    before = schema_cases({"toy": _toy(False)})
    after = schema_cases({"toy": _toy(True)})
    new = [c for c in after if c not in before]
    assert before == [c for c in after if c.key != "gain"]  # nothing else moves
    assert {c.key for c in new} == {"gain"}
    values = [c.value for c in new]
    assert 0.0 in values and any(v > 5 for v in values if isinstance(v, float))  # its range
    assert "fast" in values  # and its type


@pytest.mark.parametrize("extra", [False, True])
def test_every_generated_value_is_refused_naming_the_key(extra):
    cls = _toy(extra)
    for case in schema_cases({"toy": cls}):
        with pytest.raises(ScenarioError) as caught:
            cls(**{case.key: case.value})
        assert caught.value.key == case.dotted, case
        assert case.says in str(caught.value), (case, str(caught.value))
