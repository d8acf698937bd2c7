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

Before that, the CLI imports its verb with the collector off (:func:`imports_without_collector`):
imports make ~10^5 objects that live as long as the process and next to no garbage cycles, yet
the collector passed over them 50-65 times during ``limbd process``'s imports (``gc.get_stats``),
5-10 ms of its start-up (issue 25: ≤ 0.15 s of CPU).
"""

from __future__ import annotations

import gc
from collections.abc import Iterator
from contextlib import contextmanager


def freeze_startup_objects() -> None:
    """Exempt every object alive now from the cyclic collector's passes (see the module)."""
    gc.freeze()


@contextmanager
def imports_without_collector() -> Iterator[None]:
    """The collector off for the block (a verb's imports); on leaving, what the block made is
    frozen (as :func:`freeze_startup_objects`) and the collector is on again, as it was."""
    was_on = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        gc.freeze()
        if was_on:
            gc.enable()
