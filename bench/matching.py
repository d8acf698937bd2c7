"""Match estimated strides to reference strides (shared by the benchmarks and the tests)."""

from __future__ import annotations


def match_strides(est_end: list[float], ref_end: list[float], tol_s: float = 0.35) -> list[int | None]:
    """For every reference stride end time, the index of the estimated stride ending nearest to it
    (within ``tol_s``), or None. Each estimate is used at most once.

    End times are compared because both sides end a stride when the foot lands (ours: the
    back-dated foot-flat onset; gaitmap: mid-stance; the walker: foot-flat onset), while the start
    of a stride after a standstill is defined differently by each reference.
    """
    used: set[int] = set()
    out: list[int | None] = []
    for r in ref_end:
        best, best_d = None, tol_s
        for i, e in enumerate(est_end):
            if i in used:
                continue
            d = abs(e - r)
            if d < best_d:
                best, best_d = i, d
        if best is not None:
            used.add(best)
        out.append(best)
    return out
