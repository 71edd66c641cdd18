"""One typed source for the ERRATA entries (formation_blocks.core.conventions), read by every summary."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from formation_blocks.core.conventions import (
    CONVENTION_IDS,
    ENTRIES,
    ERRATA_IDS,
    conventions_summary,
    summary_entry,
)
from formation_blocks.scenario.model import Scenario

ERRATA_PAGE = Path(__file__).resolve().parents[1] / "docs" / "errata.md"


def assert_from_the_source(conventions: dict) -> None:
    """Every entry of a summary's ``conventions`` carries the text of its ERRATA entry."""
    by_key = {e.key: e for e in ENTRIES.values()}
    for key, entry in conventions.items():
        if key not in by_key:
            continue  # run settings beside the ERRATA entries, e.g. "integrator"
        source = by_key[key]
        allowed = {source.text} | {f"{c}: {t}" for c, t in source.choices.items()}
        assert entry["value"] in allowed, key
        assert entry["where"] == source.where, key


def test_the_ids_are_those_of_the_errata_page():
    page = ERRATA_PAGE.read_text(encoding="utf-8")
    rows = re.findall(r"^\| ([EC]\d+) \| ([^|]+) \|", page, re.M)
    documented = list({i: (i, where) for i, where in reversed(rows)}.values())[::-1]
    assert [i for i, _ in documented] == list(ENTRIES)
    assert ERRATA_IDS == tuple(f"E{k}" for k in range(1, 11))
    assert CONVENTION_IDS == tuple(f"C{k}" for k in range(1, 11))
    for id, where in documented:
        if id.startswith("E"):  # the errata table's second column is the equation
            assert where.strip() == ENTRIES[id].where, id


def test_keys_names_and_choices():
    assert ENTRIES["C6"].key == "C6_limits_velocity"
    assert ENTRIES["C6"].default == "point" and ENTRIES["C4"].default == "ideal"
    assert ENTRIES["E2"].kind == "erratum" and ENTRIES["C2"].kind == "convention"
    chosen = summary_entry("C6", "zero", note="Table 5.1")
    assert chosen["limits_velocity"] == "zero" and chosen["default"] is False
    assert chosen["value"].startswith("zero: zero velocity") and chosen["note"] == "Table 5.1"
    assert summary_entry("C4")["links"] == "ideal" and summary_entry("C4")["default"]


def test_bad_requests_say_what_exists():
    with pytest.raises(KeyError, match="no ERRATA entry 'C11'"):
        summary_entry("C11")
    with pytest.raises(KeyError, match="choose from point, origin, zero"):
        summary_entry("C6", "fastest")
    with pytest.raises(KeyError, match="C2 has no options"):
        summary_entry("C2", "on")
    with pytest.raises(KeyError, match="not among the ids"):
        conventions_summary(("E1",), C6=summary_entry("C6"))


def test_summary_is_in_document_order_and_complete():
    block = conventions_summary()
    assert list(block) == [e.key for e in ENTRIES.values()]
    assert_from_the_source(block)
    assert list(conventions_summary(("C3", "E2"))) == ["E2_roll_pd", "C3_thrust_and_tilt_clipping"]


def test_scenario_summary_reads_the_source():
    conventions = Scenario.from_dict(
        {"links": {"mode": "networked"}, "correction": {"limits_velocity": "zero"}}
    ).conventions()
    assert_from_the_source(conventions)
    assert {e.key for e in ENTRIES.values()} <= set(conventions)
    assert conventions["C4_links"]["links"] == "networked"
    assert conventions["C4_links"]["sample_period_s"] == 0.01
    assert conventions["C6_limits_velocity"]["default"] is False
    assert conventions["C8_graph"]["graph"] == "thesis"
