"""Start-up objects out of the garbage collector's full collections.

Python's full collection walks every tracked object, hundreds of thousands in a process that loaded torch,
numba and pydantic (the service) or Viser and trimesh (the scene), and holds the GIL throughout: whichever thread
triggers it (a burst of allocations does: a retrain starting, a bundle loading, a client connecting) stalls every
other thread of the process, the event loop's included. `freeze_heap()`, called once a process has started,
collects the garbage, then moves every object alive to the permanent generation (`gc.freeze`), which full
collections no longer walk.
"""

from __future__ import annotations

import gc


def freeze_heap() -> int:
    """Collect, then freeze what is alive; the number of objects frozen."""
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()
