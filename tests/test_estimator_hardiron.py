"""``HardIronFit`` alone: the circle's centre from levelled stance fields, and when it refuses."""

from __future__ import annotations

import math

import pytest

from limbd.estimator.hardiron import HardIronFit

H = 0.25  # horizontal earth field (a.u.); the field norm is 0.5


def _fit(offset: tuple[float, float], headings_deg: list[float], spread: float = 0.01) -> HardIronFit:
    f = HardIronFit(spread)
    for h in headings_deg:
        a = math.radians(h)
        f.add(offset[0] + H * math.cos(a), offset[1] + H * math.sin(a))
    return f


def test_the_offset_is_the_circle_centre_once_the_headings_spread() -> None:
    f = _fit((0.004, -0.003), [0, 60, 120, 180, 240, 300] * 3)
    c = f.solve(0.5)
    assert c is not None and f.points == 18
    assert c[0] == pytest.approx(0.004, abs=3e-4) and c[1] == pytest.approx(-0.003, abs=3e-4)


def test_headings_too_alike_give_no_offset() -> None:
    assert _fit((0.004, -0.003), [0, 5, 10, 15, 20, 25]).solve(0.5) is None
    assert _fit((0.004, -0.003), [0, 90, 180]).solve(0.5) is None  # fewer than 4 points


def test_an_offset_too_large_for_a_hard_iron_is_refused() -> None:
    assert _fit((0.12, 0.0), [0, 60, 120, 180, 240, 300] * 3).solve(0.5) is None
