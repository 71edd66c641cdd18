"""End-to-end tests of the Chapter 5 study (analysis.chapter5).

A short run (2 s) is written once per module into a folder that already holds
a stale product and a user's file; the full 12-s thesis run goes through the
command line and is marked slow.
"""

from __future__ import annotations

import io
import json
import multiprocessing
import sys
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from formation_blocks.analysis import InputError
from formation_blocks.analysis import chapter5 as ch5
from formation_blocks.core.conventions import ENTRIES

SHORT = 2.0
QP_TOLERANCE = 1e-6  # [m/s^2], the with-correction run must stay inside the corridor
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
ISSUE_RUN_KEYS = ("J_total", "J_r", "max_position_error", "max_limit_violation",
                  "qp_infeasible_steps")  # fmt: skip
HOVER_KEYS = ("poles", "step_info", "accel_limits", "terminal_velocity")


def _partials(folder: Path) -> list[Path]:
    return [p for p in folder.parent.iterdir() if p.name.startswith(f".{folder.name}.partial-")]


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    """A 2-s run into an existing folder with a stale figure and a user's file."""
    out = tmp_path_factory.mktemp("chapter5") / "results"
    out.mkdir()
    (out / "fig5_01.png").write_bytes(b"stale")
    (out / "notes.txt").write_text("mine")
    calls = []
    summary = ch5.run_chapter5(out, duration=SHORT, progress=lambda *a: calls.append(a))
    return out, summary, calls


# --------------------------------------------------------------------------- products


@pytest.mark.slow  # over 10 s
def test_every_figure_is_written_and_shows_something(short_run):
    out, _, _ = short_run
    names = sorted(p.name for p in out.glob("fig5_*.png"))
    assert names == [f"fig5_{k:02d}.png" for k in range(1, 21)]
    for name in names:
        data = (out / name).read_bytes()
        assert data.startswith(PNG_MAGIC), name
        assert len(data) > 20_000, f"{name} is suspiciously small ({len(data)} bytes)"
        image = imread(out / name)
        assert image.shape[0] >= 400 and image.shape[1] >= 600, name
        assert np.std(image[..., :3]) > 0.05, f"{name} is (nearly) blank"


@pytest.mark.slow  # over 10 s
def test_hover_products_kept_beside_the_figures(short_run):
    out, _, _ = short_run
    for name in ("fig5_01.png", "fig5_02.png", "fig5_03.png", "summary.json"):
        assert (out / "hover" / name).is_file()
    assert (out / "fig5_01.png").read_bytes() == (out / "hover" / "fig5_01.png").read_bytes()


@pytest.mark.slow  # over 10 s
def test_existing_folder_products_replaced_other_files_kept(short_run):
    out, _, _ = short_run
    assert (out / "fig5_01.png").read_bytes().startswith(PNG_MAGIC)  # stale one replaced
    assert (out / "notes.txt").read_text() == "mine"
    assert _partials(out) == []


@pytest.mark.slow  # over 10 s
def test_summary_json_has_the_issue_keys(short_run):
    out, returned, _ = short_run
    summary = json.loads((out / "summary.json").read_text())
    assert summary == returned
    for run in ("with_correction", "without_correction"):
        block = summary[run]
        for key in ISSUE_RUN_KEYS:
            assert key in block, (run, key)
        assert isinstance(block["J_total"], float) and block["J_total"] > 0
        assert len(block["J_r"]) == 6 and all(isinstance(j, float) for j in block["J_r"])
        assert block["J_total"] == pytest.approx(sum(block["J_r"]))
        assert isinstance(block["qp_infeasible_steps"], int)
        assert block["max_position_error"] > 0
    consensus = summary["consensus"]
    assert len(consensus["J_alpha"]) == 6 and all(j >= 0 for j in consensus["J_alpha"])
    assert consensus["links"]["mode"] == "networked"
    assert consensus["links"]["sample_period"] > 0 and consensus["links"]["delay"] > 0
    assert consensus["hops_from_leader"] == [1, 2, 2, 3, 4, 3]
    for key in HOVER_KEYS:
        assert summary[key], key
    assert set(summary["poles"]) == {"altitude", "yaw", "x", "y"}
    conventions = summary["conventions"]
    for number in range(1, 11):
        assert any(k.startswith(f"C{number}_") for k in conventions), f"C{number}"
    assert conventions["C6_limits_velocity"]["limits_velocity"] == "point"
    assert conventions["C4_links"]["kappa"] == 100.0
    assert conventions["C7_qp_timing"]["solver"] == "daqp"
    assert conventions["C8_graph"]["edges"] == [[1, 2], [1, 3], [2, 6], [3, 4], [4, 5]]
    for entry in ENTRIES.values():  # every erratum and convention, its text from one source
        assert conventions[entry.key]["where"] == entry.where
    timing = summary["timing"]
    for key in (*ch5.RUN_NAMES, "hover_study", "figures", "total"):
        assert isinstance(timing[key], float) and timing[key] > 0, key
    assert summary["duration"] == SHORT


@pytest.mark.slow  # the 2-s thesis study of short_run, over 10 s
def test_summary_lists_every_thesis_claim_with_its_number(short_run):
    _, summary, _ = short_run
    claims = summary["claims"]
    assert len(claims) >= 8
    for c in claims:
        assert c["status"] in ("reproduced", "refuted", "untested"), c
        assert c["source"] and c["measure"]
        assert (c["value"] is None) == (c["status"] == "untested"), c
    for run in ("with_correction", "without_correction"):  # never J_total alone
        block = summary[run]
        for key in ("J_cmd", "J_axes", "shape_error_max", "max_limit_violation_box", "J_ref"):
            assert key in block, (run, key)
        assert sum(block["J_axes"]) == pytest.approx(block["J_total"], rel=1e-9)


@pytest.mark.slow  # over 10 s
def test_summary_md_reads_as_tables(short_run):
    out, summary, _ = short_run
    text = (out / "summary.md").read_text()
    assert text.startswith("# Thesis Chapter 5")
    assert "improvement factor J_total(without) / J_total(with)" in text
    assert "Thesis claims" in text and "J_cmd, vehicles against xi^r" in text
    assert f"{summary['without_correction']['J_total']:.4g}" in text
    for heading in ("## Hover study", "## Conventions", "## Timing", "## Figures"):
        assert heading in text


@pytest.mark.slow  # over 10 s
def test_short_run_physics(short_run):
    _, summary, _ = short_run
    on, off = summary["with_correction"], summary["without_correction"]
    assert on["max_limit_violation"] <= QP_TOLERANCE
    assert on["qp_infeasible_steps"] == 0
    assert off["max_limit_violation"] > 0.1  # the climb (5.7) exceeds the limits at once
    assert on["J_total"] < off["J_total"]
    ideal = summary["consensus"]["max_distance"]["ideal"]
    assert ideal["max_error"] < 1e-9  # zeta_3 = zeta^r at once (Section 5.4)


@pytest.mark.slow  # over 10 s
def test_progress_reports_every_step(short_run):
    _, _, calls = short_run
    totals = {total for _, total, _ in calls}
    assert len(totals) == 1
    total = totals.pop()
    assert [done for done, _, _ in calls] == list(range(1, total + 1))
    labels = " ".join(label for _, _, label in calls)
    assert "hover" in labels and "Figure 5.20" in labels


# --------------------------------------------------------------------------- failures


def test_failure_leaves_the_folder_untouched(tmp_path, monkeypatch):
    out = tmp_path / "results"
    out.mkdir()
    (out / "summary.json").write_text("{}")

    def broken(runs, folder, step=None, slides=False):
        (folder / "fig5_04.png").write_bytes(b"half-written")
        raise RuntimeError("figure failed")

    monkeypatch.setattr(ch5, "thesis_runs", lambda *a, **k: object())
    monkeypatch.setattr(ch5, "write_figures", broken)
    with pytest.raises(RuntimeError, match="figure failed"):
        ch5.run_chapter5(out, duration=SHORT, progress=lambda *a: None, parallel=True)
    assert sorted(p.name for p in out.iterdir()) == ["summary.json"]
    assert (out / "summary.json").read_text() == "{}"
    assert _partials(out) == []
    assert multiprocessing.active_children() == []  # the hover worker was stopped


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"duration": 0.3}, "duration"),
        ({"duration": 2.005}, "whole number of output steps"),
        ({"links": "ideal"}, "set by the study"),
        ({"correction": False}, "set by the study"),
        ({"colour": "red"}, "unknown option 'colour'"),
    ],
)
def test_bad_requests_are_input_errors(tmp_path, kwargs, match):
    with pytest.raises(InputError, match=match):
        ch5.run_chapter5(tmp_path / "out", **kwargs)
    assert not (tmp_path / "out").exists()


def test_output_path_that_is_a_file(tmp_path, capsys):
    target = tmp_path / "taken"
    target.write_text("a file")
    assert ch5.main(["--out", str(target), "--duration", "2"]) == 2
    assert "exists and is not a folder" in capsys.readouterr().err
    assert target.read_text() == "a file"


def test_command_line_rejects_bad_duration(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        ch5.main(["--out", str(tmp_path / "x"), "--duration", "-1"])
    assert exit_.value.code == 2
    assert "duration" in capsys.readouterr().err


def test_wired_as_a_cli_subcommand(tmp_path, capsys):
    from formation_blocks.analysis.cli import Subcommand, build_parser

    parser = build_parser(
        (Subcommand("thesis", "formation_blocks.analysis.chapter5", "Chapter 5"),)
    )
    target = tmp_path / "taken"
    target.write_text("a file")
    args = parser.parse_args(["thesis", "--out", str(target), "--duration", "2"])
    assert args.duration == 2.0
    assert args._run(args) == 2  # main() accepts the parsed options
    assert "exists and is not a folder" in capsys.readouterr().err


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_display_only_on_a_terminal(monkeypatch):
    monkeypatch.setattr(sys, "stdout", io.StringIO())
    assert ch5._default_progress() is None
    terminal = _Terminal()
    monkeypatch.setattr(sys, "stdout", terminal)
    display = ch5._default_progress()
    display(1, 2, "formation run with correction")
    display(2, 2, "Figure 5.4")
    display.close()
    assert "Figure 5.4" in terminal.getvalue()
    monkeypatch.setitem(sys.modules, "tqdm", None)  # not installed: one line per step
    display = ch5._default_progress()
    display(1, 2, "hover study")
    assert "[ 1/2] hover study" in terminal.getvalue()


# --------------------------------------------------------------------------- pieces


def test_figure_table_names_one_file_per_thesis_figure():
    assert [spec.filename for spec in ch5.FIGURES] == [f"fig5_{k:02d}.png" for k in range(1, 21)]
    assert [spec.number for spec in ch5.FIGURES] == [f"5.{k}" for k in range(1, 21)]


def test_snapshot_times_fit_the_run():
    assert ch5._snapshot_times(12.0) == ch5.SNAPSHOT_TIMES
    assert max(ch5._snapshot_times(2.0)) == pytest.approx(2.0)


def test_extra_outputs_export_the_chosen_vehicles_zeta():
    specs = [f"max_distance3.zeta[{k}]" for k in range(6)]
    plain = ch5.formation_diagram(links="networked", correction=False)
    exported = ch5.formation_diagram(links="networked", correction=False, extra_outputs=specs)
    assert exported.outputs[-6:] == [f"max_distance3_zeta[{k}]" for k in range(6)]
    assert not any(s.startswith("max_distance3.zeta") for s in exported.ignore_outputs)
    assert plain.outputs == exported.outputs[:-6]
    with pytest.raises(ValueError, match="exported already"):
        ch5.formation_diagram(extra_outputs=["reference_controller.qp_slack"])


def test_summary_requires_the_hover_keys():
    with pytest.raises(RuntimeError, match="hover study's summary lacks"):
        ch5.chapter5_summary(None, {"poles": {}}, {})  # type: ignore[arg-type]


# --------------------------------------------------------------------------- the thesis run


@pytest.mark.slow
def test_thesis_run_from_the_command_line(tmp_path, capsys):
    out = tmp_path / "results"
    assert ch5.main(["--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "improvement factor" in printed and "J_alpha networked" in printed
    summary = json.loads((out / "summary.json").read_text())
    on, off = summary["with_correction"], summary["without_correction"]
    assert off["J_total"] / on["J_total"] > 2
    assert summary["improvement_factor"] == pytest.approx(off["J_total"] / on["J_total"])
    assert on["max_limit_violation"] <= QP_TOLERANCE
    assert on["qp_infeasible_steps"] == 0
    assert off["max_limit_violation"] > 5  # the rotation (5.8) demands far more than the limits
    j_alpha = summary["consensus"]["J_alpha"]
    assert int(np.argmax(j_alpha)) + 1 == 5  # three vehicles between it and the VL (5.3)
    assert min(j_alpha) == j_alpha[0]
    assert summary["consensus"]["J_alpha_grows_with_hops"]
    status = {c["claim"]: c["status"] for c in summary["claims"]}
    assert status["J_total is far lower with the reference correction"] == "reproduced"
    assert status["the correction limits only z and alpha"] == "refuted"  # c_a in x too
    assert (status["the correction improves position keeping against the commanded motion"]
            == "refuted")  # J_cmd 381.5 with, 338.7 without  # fmt: skip
    assert on["J_cmd"] > off["J_cmd"]
    assert len(list(out.glob("fig5_*.png"))) == 20
    assert _partials(out) == []
