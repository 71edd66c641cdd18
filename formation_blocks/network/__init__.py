"""Communication that is not ideal: links with delay and loss, faults, delay margins.

``model`` (network settings and link blocks), ``faults`` (link and vehicle
faults, reachability), ``delay_margin`` (the delay margin of (4.4)).
"""

from formation_blocks.network import model as _model
from formation_blocks.network.model import *  # noqa: F403  the public names of the model

__all__ = list(_model.__all__)
