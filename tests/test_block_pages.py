"""The block pages of the documentation list what the code has."""

from __future__ import annotations

import inspect
import re
from pathlib import Path

from formation_blocks import VEHICLE_SIGNALS
from formation_blocks.formation import formation_diagram

DOCS = Path(__file__).resolve().parents[1] / "docs"


def test_the_formation_page_lists_every_argument_of_formation_diagram():
    page = (DOCS / "blocks" / "formation.md").read_text(encoding="utf-8")
    table = page.split("## Arguments", 1)[1].split("\n\n", 2)[1]
    listed = {
        name for row in table.splitlines() for name in re.findall(r"`(\w+)`", row.split("|")[1])
    }
    arguments = set(inspect.signature(formation_diagram).parameters)
    assert arguments - listed == set(), "add these to docs/blocks/formation.md, Arguments"
    assert listed - arguments == set(), "docs/blocks/formation.md lists arguments that are gone"


def test_the_api_page_states_every_vehicle_signal():
    api = (DOCS / "api.md").read_text(encoding="utf-8")
    text = api.split(".. autodata:: VEHICLE_SIGNALS", 1)[1].split("\n.. ", 1)[0]
    groups = {"f_t", "u", "tilt_des", "position", "attitude", "velocity", "rates"}
    for name in groups:
        assert name in VEHICLE_SIGNALS and f"``{name}``" in text, name
