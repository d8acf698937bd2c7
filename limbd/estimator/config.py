"""Estimator parameters, named after the paper's symbols; the ``[estimator]`` table of the config.

Field types are limited to float, int, bool, str and tuple[float, ...] so that ``limbd.config``
can type-check the TOML generically. Validation errors are ``ValueError`` with the key's name.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class EstimatorConfig:
    beta_marg: float = 0.041  # Madgwick gain ζ (eq. 10), MARG
    beta_imu: float = 0.033  # Madgwick gain ζ, IMU-only
    use_magnetometer: bool = True

    def __post_init__(self) -> None:
        for key in ("beta_marg", "beta_imu"):
            if not 0 <= getattr(self, key) <= 5:
                raise ValueError(f"{key} must be within 0..5, not {getattr(self, key)}")
