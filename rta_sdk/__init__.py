"""rta-sdk: runtime assurance with the Dynamic Simplex strategy (Luo et al., ICCPS 2023).

Embedding::

    from rta_sdk import Arbiter, load_config
    arbiter = Arbiter(load_config("rta.toml"))
    decision = arbiter.step(observation)
    forward_commands_of(decision.controller)
"""

from ._version import __version__
from .arbiter import Arbiter
from .config import RtaConfig, load_config
from .errors import (
    ConfigError,
    MissingExtraError,
    ModelInputError,
    ModelLoadError,
    ObservationError,
    PlannerError,
    RtaError,
)
from .schema import Feature, FeatureKind, FeatureSchema, av_schema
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
    "load_config",
]
