"""Estimation cores: the ground track filter (pure, no I/O)."""

from common.estimation.ekf import (
    ESTIMATOR_PARAM_RANGES,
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
    "ESTIMATOR_PARAM_RANGES", "EstimatorParams", "FixInput", "ParamRange", "TrackEvent",
    "TrackFilter", "TrackState", "UpdateResult", "coerce_param", "cv_process_noise",
    "replace_param", "van_loan_discretise",
]
