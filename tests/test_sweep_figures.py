"""The sweep's sensitivity figure shows J_total relative to its mean, so noise stays flat."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest


def test_a_small_spread_is_drawn_flat_and_a_large_one_fills_the_axis(tmp_path, monkeypatch):
    import matplotlib.pyplot as plt

    from formation_blocks.analysis.sweep import MIN_RELATIVE_RANGE, write_figures

    drawn = []
    monkeypatch.setattr(plt, "close", drawn.append)  # keep the figures to read them back
    ds = SimpleNamespace(attrs={"axes": json.dumps(["gains.k1x"]), "random_axes": "[]"})
    k1x = np.repeat([1.0, 1.1, 1.2, 1.3], 4)
    for wiggle, want in ((0.006, 0.6), (0.3, 30.0)):  # medians 0.6 % and 30 % apart
        drawn.clear()
        J = 80.0 * (1 + wiggle * (k1x - 1.15) / 0.3) * (1 + 1e-4 * np.tile([-1, 1, -1, 1], 4))
        table = pd.DataFrame({"gains.k1x": k1x, "J_total": J, "status": ["ok"] * 16})
        names = write_figures(ds, table, tmp_path)
        assert "sensitivity_gains_k1x.png" in names
        ax = drawn[-1].axes[0]
        median = ax.lines[0].get_ydata()
        assert np.ptp(median) == pytest.approx(want, rel=0.02)  # [% of the mean]
        assert abs(np.mean(J) * (1 + median[0] / 100) - np.median(J[:4])) < 1e-9
        low, high = ax.get_ylim()
        assert low <= -MIN_RELATIVE_RANGE and high >= MIN_RELATIVE_RANGE
        if want < 1:  # the 0.6 % spread covers under a tenth of the axis: no trend drawn
            assert np.ptp(median) < 0.1 * (high - low)
        else:
            assert np.ptp(median) > 0.5 * (high - low)
        assert f"span {want:.2g} % of the mean" in ax.get_title()
