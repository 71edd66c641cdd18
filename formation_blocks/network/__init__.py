"""Communication that is not ideal: links with delay and loss, faults, delay margins.

``model`` (network settings and link blocks), ``faults`` (link and vehicle
faults, reachability), ``delay_margin`` (the delay margin of (4.4)).
"""

from formation_blocks.network.model import (
    NEVER,
    GilbertElliott,
    LinkSettings,
    NetworkModel,
    consensus_lag,
    neighbour_mixer,
    network_link,
    packet_schedule,
)

__all__ = [
    "GilbertElliott",
    "LinkSettings",
    "NetworkModel",
    "network_link",
    "neighbour_mixer",
    "packet_schedule",
    "consensus_lag",
    "NEVER",
]
