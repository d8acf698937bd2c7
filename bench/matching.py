"""Match estimated strides to reference strides by time overlap (shared by benchmarks and tests)."""

from __future__ import annotations


def match_strides(
    est: list[tuple[float, float]], ref: list[tuple[float, float]], min_overlap: float = 0.6
) -> list[int | None]:
    """For every reference stride (t_start, t_end), the index of the estimated stride overlapping it
    the most (at least ``min_overlap`` of both durations), or None. Each estimate is used once."""
    used: set[int] = set()
    out: list[int | None] = []
    for rs, re in ref:
        best, best_ov = None, 0.0
        for i, (es, ee) in enumerate(est):
            if i in used:
                continue
            ov = min(re, ee) - max(rs, es)
            if ov <= 0:
                continue
            f = ov / max(re - rs, ee - es)
            if f > best_ov:
                best, best_ov = i, f
        if best is not None and best_ov >= min_overlap:
            used.add(best)
            out.append(best)
        else:
            out.append(None)
    return out
