"""Hardware-free stand-ins: a synthetic walker with ground truth, an IMU model, the Xbus Master emulator.

``limbd.sim.generate`` and ``limbd.sim.SCENARIOS`` are re-exported lazily so that importing the
emulator does not pay for the walker and vice versa.
"""

from __future__ import annotations

from typing import Any


def __getattr__(name: str) -> Any:
    if name == "generate":
        from limbd.sim.gait import generate

        return generate
    if name == "SCENARIOS":
        from limbd.sim.scenarios import SCENARIOS

        return SCENARIOS
    raise AttributeError(f"module 'limbd.sim' has no attribute {name!r}")
