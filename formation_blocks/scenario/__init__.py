"""Scenario files: a TOML description of one run, validated, documented and run."""

from formation_blocks.scenario.model import (
    SCENARIO_DIR,
    TABLES,
    CorrectionSettings,
    FormationSettings,
    GraphSettings,
    LinksSettings,
    RunSettings,
    Scenario,
    ScenarioError,
    TrajectorySegment,
    TrajectorySettings,
    attribute_docstrings,
    docs_with_reference,
    key_reference,
    list_scenarios,
    load_scenario,
    scenario_path,
)

__all__ = [
    "ScenarioError",
    "Scenario",
    "RunSettings",
    "FormationSettings",
    "GraphSettings",
    "LinksSettings",
    "TrajectorySettings",
    "TrajectorySegment",
    "CorrectionSettings",
    "TABLES",
    "SCENARIO_DIR",
    "attribute_docstrings",
    "docs_with_reference",
    "key_reference",
    "load_scenario",
    "list_scenarios",
    "scenario_path",
]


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
        return LinksSettings
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
