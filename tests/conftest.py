"""Shared fixtures: the Table 5.2 vehicle at hover, built once per session; background jobs."""

from __future__ import annotations

import pytest
from background_jobs import BackgroundJobs

import formation_blocks as fb


@pytest.fixture(scope="session")
def quad_params() -> fb.QuadrotorParams:
    """Table 5.2 physical constants."""
    return fb.QuadrotorParams()


@pytest.fixture(scope="session")
def vehicle_gains() -> fb.VehicleGains:
    """Table 5.2 controller gains."""
    return fb.VehicleGains()


@pytest.fixture(scope="session")
def hover(quad_params, vehicle_gains):
    """The closed-loop vehicle at its hover equilibrium, exactly linearized."""
    from formation_blocks.analysis.hover import hover_equilibrium

    return hover_equilibrium(quad_params, vehicle_gains)


# --------------------------------------------------------------------------- background jobs
# Tests that mostly wait on other processes (pip filling a fresh environment, notebooks in
# real kernels) mark their work @pytest.mark.background(job=...); see tests/background_jobs.py.

_JOBS = BackgroundJobs()


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "background(job=...): job(folder, run) starts when the session does (conftest)"
    )


def pytest_collection_modifyitems(session, config, items):
    """Tests that read a background job go last, to give their jobs the whole session."""
    waiting = [item for item in items if item.get_closest_marker("background")]
    items[:] = [item for item in items if not item.get_closest_marker("background")] + waiting


def pytest_collection_finish(session):
    if session.config.option.collectonly:
        return
    _JOBS.start(
        [
            (item.nodeid, item.get_closest_marker("background").kwargs["job"])
            for item in session.items
            if item.get_closest_marker("background")
        ]
    )


def pytest_sessionfinish(session, exitstatus):
    _JOBS.stop()


@pytest.fixture
def background(request):
    """What this test's background job returned (it raises what the job raised)."""
    return _JOBS.result(request.node.nodeid)
