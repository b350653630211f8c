"""The interpreter's cyclic garbage collector, set for a long-running server.

CPython's collector looks for reference cycles among every container object it tracks. A
server that has imported pandas, SciPy, pingouin, statsmodels and plotly tracks about 300,000
of them before its first request, all alive until it stops; yet each full collection walks
them all again, and with the default thresholds (700, 10, 10) the statistics of a 2,000
participant study trigger dozens of full collections. Measured on the results view after a
corrected answer (docs/benchmarks.md, "The collector"): 7.7 of 34 CPU seconds went to full
collections, 0.8 s to all collections once the start-up heap was frozen and the youngest
generation collected every 10,000 allocations instead of 700.

Nothing here changes which objects are freed: objects without cycles are freed by their
reference counts as before, and cycles made after start-up are still collected, only in
larger batches. The frozen start-up heap (modules, classes, the app and its routes) is alive
until the process stops anyway.
"""

from __future__ import annotations

import gc

#: Allocations (net of deallocations) of tracked objects between young collections: at
#: CPython's 700 a results view or a tablet's request triggers hundreds of them.
YOUNG_GENERATION_THRESHOLD = 10_000


def tune_collector() -> None:
    """Collect the youngest generation every :data:`YOUNG_GENERATION_THRESHOLD` allocations;
    the older generations keep CPython's ratios."""
    _, middle, oldest = gc.get_threshold()
    gc.set_threshold(YOUNG_GENERATION_THRESHOLD, middle, oldest)


def freeze_startup_heap() -> int:
    """Collect once, then move every object alive now out of the collector's sight.

    Called when start-up is done (imports, the app, its routes): those objects live as long
    as the process, and later full collections no longer walk them. Called again after a
    later import (the statistics stack, imported beside start-up), it freezes that too.
    Returns how many objects are frozen in all.
    """
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()
