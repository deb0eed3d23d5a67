"""One process-wide host thread beside the caller's, for numpy, scipy and libigl work that releases the GIL.

Started once (a thread started per outer iteration cost up to 20 ms while the other one held
the cores). The fit runs two things at a time, one on this thread and one on its own: the two
closest-point searches, the direct solve's two halves of the weighted products. One worker, not
two: glibc gives each thread that allocates its own heap, which keeps its high-water mark (about
40 MB a thread at scale), so the halves run where their memory is already held.
"""

from __future__ import annotations

import functools
from concurrent.futures import ThreadPoolExecutor


@functools.cache
def pool() -> ThreadPoolExecutor:
    """The shared :class:`~concurrent.futures.ThreadPoolExecutor` (one worker)."""
    return ThreadPoolExecutor(max_workers=1, thread_name_prefix="fitting")
