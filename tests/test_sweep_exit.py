"""A sweep's exit status and its sweep-file errors: one line naming the key."""

from __future__ import annotations

import pytest

from formation_blocks.analysis.cli import main
from formation_blocks.sweeps.runner import SweepError, load_sweep, sweep

pytest.importorskip("xarray")


def _sweep(tmp_path, text: str, *extra: str) -> int:
    file = tmp_path / "s.toml"
    file.write_text(text)
    return main(["sweep", str(file), "--out", str(tmp_path / "out"), "--no-figures", *extra])


def test_a_sweep_in_which_every_run_failed_exits_non_zero(tmp_path, capsys):
    """kappa past RK4's limit (2.785 / dt = 278.5): every run is refused by the step check."""
    status = _sweep(
        tmp_path, '[fixed]\n"run.duration" = 0.6\n[grid]\n"links.kappa" = [300.0, 400.0]\n'
    )
    out, err = capsys.readouterr()
    assert status == 3 and out.startswith("2 of 2 runs stored")
    assert err.count("\n") == 1 and "every one of the 2 runs failed" in err and "diverged" in err


def test_a_sweep_with_one_good_run_exits_zero(tmp_path, capsys):
    status = _sweep(
        tmp_path, '[fixed]\n"run.duration" = 0.6\n[grid]\n"links.kappa" = [100.0, 400.0]\n'
    )
    assert status == 0 and capsys.readouterr().out.startswith("2 of 2 runs stored")


@pytest.mark.parametrize(
    "spec, message",
    [
        ({"trace_step": float("nan")}, "trace_step: expected a positive finite time"),
        ({"trace_step": float("inf")}, "trace_step: expected a positive finite time"),
        ({"replicates": 10**6, "grid": {"gains.k1x": [0.3, 0.35]}}, "replicates: the sweep has 2e"),
        ({"random": {"samples": 10**12, "gains.k1x": {"uniform": [0.2, 0.4]}}}, "random.samples: "),
        ({"grid": {f"gains.k{i}x": [0.3, 0.31, 0.32] for i in (1, 2)} | {
            f"vehicle.{k}": [0.5, 0.6, 0.7, 0.8] for k in ("m", "Ixx", "Iyy", "Izz", "l", "b",
                                                            "d", "ft_max", "theta_max", "phi_max")}},
         "grid: the sweep has 9.44e\\+06 runs"),
    ],
    ids=["nan trace_step", "inf trace_step", "replicates", "samples", "grid"],
)  # fmt: skip
def test_sweep_file_mistakes_name_the_key(spec, message):
    with pytest.raises(SweepError, match=message):
        load_sweep(spec)


def test_trace_instants_are_bounded_before_the_store_is_made(tmp_path):
    with pytest.raises(SweepError, match="trace_step = 1e-09 s gives 1e\\+09 trace instants"):
        sweep({"trace_step": 1e-9, "fixed": {"run.duration": 1.0}}, tmp_path, workers=1)
    assert not (tmp_path / "results.zarr").exists()


def test_a_sweep_file_that_is_not_utf8_is_one_line(tmp_path, capsys):
    file = tmp_path / "s.toml"
    file.write_bytes(b'name = "\xff\xfe"\n')
    assert main(["sweep", str(file), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not UTF-8 text" in err and str(file) in err


def test_no_casadi_dump_reaches_the_user(tmp_path, capsys):
    """A trajectory scaled by 1e300 makes the correction QP's bounds inf: CasADi prints the
    QP's every input (163 lines) on the way to the error. A sweep records the run's error in
    one line and prints none of it; so does a single run of the same scenario."""
    status = _sweep(
        tmp_path, '[fixed]\n"run.duration" = 0.6\n[grid]\n"trajectory.scale" = [1.0, 1e300]\n'
    )
    out, err = capsys.readouterr()
    assert status == 0 and out.startswith("2 of 2 runs stored")
    assert "Input 0" not in err and "Function " not in err, err[:500]
    import xarray as xr

    ds = xr.open_zarr(tmp_path / "out" / "results.zarr")
    assert list(ds["status"].values) == ["finished", "diverged"]
    assert "the simulation diverged" in ds["error"].values[1]
    scenario = tmp_path / "scaled.toml"
    scenario.write_text(ds["scenario"].values[1])
    status = main(["simulate", str(scenario), "--out", str(tmp_path / "one")])
    out, err = capsys.readouterr()
    assert status == 3 and err.count("\n") == 1 and "the simulation diverged" in err, err[:500]
    assert not (tmp_path / "one").exists()
