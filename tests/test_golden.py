"""Golden results: fresh thesis and hover runs against tests/golden/.

The tolerances and their reasons are in
:data:`formation_blocks.analysis.golden.TOLERANCES`; a deliberate change rewrites
the files with ``python -m formation_blocks.analysis.golden --update``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from formation_blocks.analysis import golden

GOLDEN = Path(__file__).resolve().parent / "golden"
"""This checkout's golden records."""


@pytest.fixture(scope="module")
def thesis():
    return golden.thesis_record()


def test_thesis_run_matches_the_golden_record(thesis):
    assert golden.differences("thesis", thesis, folder=GOLDEN) == []


def test_golden_record_holds_the_thesis_numbers():
    """The stored file itself carries the numbers the README and the thesis report."""
    scalars, arrays = golden.load("thesis", folder=GOLDEN)
    on, off = scalars["with_correction"]["J_total"], scalars["without_correction"]["J_total"]
    assert round(off, 1) == 338.7 and round(on, 2) == 79.65
    assert round(off / on, 2) == 4.25
    assert scalars["without_correction"]["J_total"] == pytest.approx(
        sum(scalars["without_correction"]["J_r"]), rel=1e-12
    )
    assert arrays["time"][-1] == pytest.approx(12.0)
    assert arrays["with_correction/positions"].shape == (6, 3, arrays["time"].size)
    assert arrays["with_correction/xi_c"].shape == (6, arrays["time"].size)


def test_a_change_beyond_the_tolerance_is_reported(thesis, tmp_path):
    """The comparison can fail: nudge stored numbers just past their tolerance."""
    scalars, arrays = golden.load("thesis", folder=GOLDEN)
    tol_j = golden.TOLERANCES["J"]
    scalars["with_correction"]["J_total"] *= 1 + 2 * tol_j.rtol
    arrays = dict(arrays)
    xi_c = arrays["networked/xi_c"].copy()
    xi_c[3, 50] += 10 * golden.TOLERANCES["trajectory"].atol + 1e-8 * abs(xi_c[3, 50])
    arrays["networked/xi_c"] = xi_c
    golden.save("thesis", scalars, arrays, folder=tmp_path)
    diffs = golden.differences("thesis", thesis, folder=tmp_path)
    assert len(diffs) == 2, diffs
    assert diffs[0].startswith("with_correction.J_total:")
    assert diffs[1].startswith("networked/xi_c[3, 50]:")


def test_a_missing_key_is_reported(thesis, tmp_path):
    scalars, arrays = golden.load("thesis", folder=GOLDEN)
    del scalars["networked"]["J_alpha"]
    golden.save("thesis", scalars, arrays, folder=tmp_path)
    (diff,) = golden.differences("thesis", thesis, folder=tmp_path)
    assert diff.startswith("networked: keys")


def test_update_and_check_from_the_command_line(tmp_path, capsys, monkeypatch):
    hover = json.loads((GOLDEN / "hover.json").read_text())
    monkeypatch.setattr(golden, "_compute", lambda name: (hover, None))
    assert golden.main(["hover", "--update", "--dir", str(tmp_path)]) == 0
    assert json.loads((tmp_path / "hover.json").read_text()) == hover
    assert golden.main(["hover", "--dir", str(tmp_path)]) == 0
    assert "hover: agrees" in capsys.readouterr().out
    hover["terminal_velocity"]["x"] += 1e-6
    assert golden.main(["hover", "--dir", str(tmp_path)]) == 1
    assert "terminal_velocity.x" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        golden.main(["hovr"])


@pytest.mark.slow
def test_hover_summary_matches_the_golden_record():
    diffs = golden.differences("hover", folder=GOLDEN)
    assert diffs == []
    stored, _ = golden.load("hover", folder=GOLDEN)
    np.testing.assert_allclose(
        [stored["table_5_1"][row]["thesis"] for row in ("x", "y", "z_pos", "z_neg")],
        [0.5, 0.5, 1.8, 9.81],
    )
