"""Parameter sweeps on Dask into Zarr: many runs of one scenario, resumable.

The sweep file is described in :mod:`formation_blocks.sweeps.spec`; the modules are
``spec``, ``plan``, ``worker``, ``store`` (with ``manifest``), ``dask`` (with
``addresses``) and ``runner`` (:func:`sweep`).
"""

from formation_blocks.sweeps import runner as _runner
from formation_blocks.sweeps.runner import *  # noqa: F403  the public names of the runner

__all__ = list(_runner.__all__)
