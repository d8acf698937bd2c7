"""Keep the cyclic garbage collector off what start-up made: ``gc.freeze()`` before the loop.

Why: the per-sample loop allocates many small containers (vectors as tuples, messages as dicts),
so CPython's collector runs often, and each of its older-generation passes walks every tracked
object alive, which after the imports (numpy, the MCAP writers, the config, the estimator) is
some 10^5 objects that live as long as the process. Measured with ``perf record`` on
``limbd process --out`` of a real 115 s foot walk (the compiled build, bench_process.py's g42):
20 % of the loop's samples were in the collector (``gc_collect_main``, ``visit_decref``,
``visit_reachable``, the traversals); with the start-up objects frozen, under 1 %.
``gc.freeze()`` moves every object alive now into a permanent generation that no collection
scans; cycles made later are still collected as before. What it costs: whatever garbage is
alive at the call is never freed (nothing is collected first: a full ``gc.collect()`` would take
longer than the whole start-up's collections it saves).

Called where the loop begins: ``limbd process`` and ``Pipeline.feed_recording`` (report, export)
once the pipeline is built, the daemon once the device is up.
"""

from __future__ import annotations

import gc


def freeze_startup_objects() -> None:
    """Exempt every object alive now from the cyclic collector's passes (see the module)."""
    gc.freeze()
