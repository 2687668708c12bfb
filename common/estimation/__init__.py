"""Estimation cores: the ground track filter (pure, no I/O)."""

from common.estimation.ekf import (
    EstimatorParams,
    FixInput,
    ParamRange,
    TrackEvent,
    TrackFilter,
    TrackState,
    UpdateResult,
    coerce_param,
    cv_process_noise,
    replace_param,
    van_loan_discretise,
)

__all__ = [
    "EstimatorParams", "FixInput", "ParamRange", "TrackEvent",
    "TrackFilter", "TrackState", "UpdateResult", "coerce_param", "cv_process_noise",
    "replace_param", "van_loan_discretise",
]
