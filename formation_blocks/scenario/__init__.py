"""Scenario files: a TOML description of one run, validated, documented and run."""

from formation_blocks.scenario import model as _model
from formation_blocks.scenario.model import *  # noqa: F403  the public names of the model

__all__ = list(_model.__all__)


def __getattr__(name: str):
    """``LinkSettings``, the old name of :class:`LinksSettings` (deprecated: it was also
    the name of :class:`formation_blocks.network.LinkSettings`)."""
    if name == "LinkSettings":
        import warnings

        warnings.warn(
            "formation_blocks.scenario.LinkSettings is now LinksSettings (the [links] table); "
            "formation_blocks.LinkSettings is the network's per-link settings",
            DeprecationWarning,
            stacklevel=2,
        )
        return _model.LinksSettings
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
