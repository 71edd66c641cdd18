"""Parameter sweeps on Dask into Zarr: many runs of one scenario, resumable."""

from formation_blocks.sweeps.runner import (
    DOFS,
    STORE_NAME,
    Axis,
    SweepError,
    SweepSpec,
    UnauthenticatedSchedulerWarning,
    check_store,
    load_sweep,
    run_chunk,
    sweep,
)

__all__ = [
    "SweepError",
    "UnauthenticatedSchedulerWarning",
    "Axis",
    "SweepSpec",
    "load_sweep",
    "sweep",
    "check_store",
    "run_chunk",
    "STORE_NAME",
    "DOFS",
]
