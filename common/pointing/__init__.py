"""Pointing cores: mount model, travel limits, pointing law, gimbal safety gate (pure)."""

from common.pointing.law import (
    POINTING_PARAM_RANGES,
    PointingLaw,
    PointingParams,
    Setpoint,
    TrackSample,
    unwrap_within,
)
from common.pointing.mount import (
    MOUNT_PARAM_RANGES,
    TRAVEL_PARAM_RANGES,
    MountModel,
    MountParams,
    TravelLimits,
    wrap_pi,
)
from common.pointing.safety_gate import (
    SAFETY_PARAM_RANGES,
    Command,
    GateEvent,
    SafetyGate,
    SafetyParams,
)

__all__ = [
    "POINTING_PARAM_RANGES", "PointingLaw", "PointingParams", "Setpoint", "TrackSample",
    "unwrap_within", "MOUNT_PARAM_RANGES", "TRAVEL_PARAM_RANGES", "MountModel", "MountParams",
    "TravelLimits", "wrap_pi", "SAFETY_PARAM_RANGES", "Command", "GateEvent", "SafetyGate",
    "SafetyParams",
]
