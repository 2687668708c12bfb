"""Pointing cores: mount model, travel limits, pointing law, gimbal safety gate (pure)."""

from common.pointing.law import (
    PointingLaw,
    PointingParams,
    Setpoint,
    TrackSample,
    unwrap_within,
)
from common.pointing.mount import (
    MountModel,
    MountParams,
    TravelLimits,
    wrap_pi,
)
from common.pointing.safety_gate import (
    Command,
    GateEvent,
    SafetyGate,
    SafetyParams,
)

__all__ = [
    "PointingLaw", "PointingParams", "Setpoint", "TrackSample",
    "unwrap_within", "MountModel", "MountParams",
    "TravelLimits", "wrap_pi", "Command", "GateEvent", "SafetyGate",
    "SafetyParams",
]
