"""One process-wide pool of two host threads for numpy, scipy and libigl work that releases the GIL.

Started once (a thread started per outer iteration cost up to 20 ms while the other one held
the cores); the fit's two closest-point searches and the direct solve's two halves of the
weighted products run on it.
"""

from __future__ import annotations

import functools
from concurrent.futures import ThreadPoolExecutor


@functools.cache
def pool() -> ThreadPoolExecutor:
    """The shared :class:`~concurrent.futures.ThreadPoolExecutor` (two workers)."""
    return ThreadPoolExecutor(max_workers=2, thread_name_prefix="fitting")
