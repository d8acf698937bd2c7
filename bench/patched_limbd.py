"""``limbd`` with an experimental estimator patch applied: ``python bench/patched_limbd.py PATCH[,PATCH] ARGS...``.

Why: ``bench_realdata.py --patch NAME`` measures a proposed estimator change (see
``realdata_diag.PATCHES`` and docs/realdata-findings.md) through the same real ``limbd process``
subprocess as the defaults, before the change is made in ``limbd/estimator``. Bench-only.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

if __name__ == "__main__":
    import realdata_diag

    for name in sys.argv[1].split(","):
        realdata_diag.PATCHES[name]()
    from limbd.cli import main

    raise SystemExit(main(sys.argv[2:]))
