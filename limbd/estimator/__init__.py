"""Pure per-sample computation: orientation, stance and gait phases, ZUPT trajectory, strides, chain.

Public API: ``LimbEstimator`` (``limb.py``), ``EstimatorConfig`` (``config.py``), ``ImuReading``,
``LimbPose``, ``Stride``, ``Update`` (``types.py``). No I/O, no clocks, deterministic.
"""

from limbd.estimator.config import EstimatorConfig
from limbd.estimator.limb import LimbEstimator
from limbd.estimator.types import PHASES, SEGMENTS, ImuReading, LimbPose, Stride, Update

__all__ = ["PHASES", "SEGMENTS", "EstimatorConfig", "ImuReading", "LimbEstimator", "LimbPose", "Stride", "Update"]
