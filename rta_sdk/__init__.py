"""rta-sdk: runtime assurance with the Dynamic Simplex strategy (Luo et al., ICCPS 2023).

Embedding (README.md has a runnable example)::

    from rta_sdk import Arbiter, load_config
    arbiter = Arbiter(load_config("rta.toml"))   # rta config default > rta.toml
    decision = arbiter.step(observation)         # never raises: faults fail closed
    forward_commands_of(decision.controller)
"""

from ._version import __version__
from .arbiter import Arbiter
from .clock import ManualClock
from .config import RtaConfig, config_from_mapping, config_from_toml, load_config
from .errors import (
    ConfigError,
    MissingExtraError,
    ModelInputError,
    ModelLoadError,
    ObservationError,
    PlannerError,
    RtaError,
)
from .schema import Feature, FeatureKind, FeatureSchema, av_schema, nominal_av_features
from .types import (
    Assessment,
    ControlAction,
    Decision,
    EventKind,
    Observation,
    PlannerAdvice,
    Reason,
    Scores,
    State,
    SwitchKind,
    Verdict,
)

__all__ = [
    "Arbiter",
    "Assessment",
    "ConfigError",
    "ControlAction",
    "Decision",
    "EventKind",
    "Feature",
    "FeatureKind",
    "FeatureSchema",
    "ManualClock",
    "MissingExtraError",
    "ModelInputError",
    "ModelLoadError",
    "Observation",
    "ObservationError",
    "PlannerAdvice",
    "PlannerError",
    "Reason",
    "RtaConfig",
    "RtaError",
    "Scores",
    "State",
    "SwitchKind",
    "Verdict",
    "__version__",
    "av_schema",
    "config_from_mapping",
    "config_from_toml",
    "load_config",
    "nominal_av_features",
]
