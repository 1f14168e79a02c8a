"""Give the C heap's free memory back to the system now and then (glibc's ``malloc_trim``).

A daemon that runs for a shift allocates and frees small blocks thousands of
times a second (numpy's temporaries, bytes read from the device, JSON payloads).
glibc's allocator keeps what is freed for reuse and returns it to the system only
from the top of each heap, so free blocks left between live ones stay resident:
measured on ``benchmarks/stream.py --scenario static`` at 2 x 1600 Hz, the
daemon's resident set grew by about 3 MiB in 5 minutes (0.4 MiB/min at first,
still growing after 10 minutes) while the Python heap (``tracemalloc``) stayed
flat to 0.03 MiB and a zenoh session publishing the same messages alone stayed
flat: memory freed, not leaked.  ``malloc_trim(0)`` every :data:`PERIOD_S`
releases the free pages of every arena (``madvise``) and the resident set stays
flat (+0.6 MiB over the same 5 minutes).

Only where the C library has ``malloc_trim`` (glibc); elsewhere (musl, macOS) it
does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import time
from collections.abc import Callable

_log = logging.getLogger("cpe.daemon")

#: How often (s) the daemon trims its heap.
PERIOD_S = 10.0


def _libc_trim() -> Callable[[int], int] | None:
    """glibc's ``malloc_trim(pad)`` (returns 1 when memory was released), or None."""
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name)
        trim = libc.malloc_trim
    except (OSError, AttributeError, TypeError):
        return None
    trim.argtypes = [ctypes.c_size_t]
    trim.restype = ctypes.c_int
    return trim


class HeapTrimmer:
    """Calls ``malloc_trim(0)`` at most every ``period_s`` seconds, when asked.

    Args:
        period_s: the least time (s) between two trims.
        trim: the trimming function (default: glibc's; None where there is none).
        clock: monotonic seconds.
    """

    def __init__(self, period_s: float = PERIOD_S, trim: Callable[[int], int] | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.period_s = float(period_s)
        self._trim = trim if trim is not None else _libc_trim()
        self._clock = clock
        self._next = clock() + self.period_s
        self.trims = 0
        self.last_s: float | None = None  # how long the last trim took (s)

    @property
    def available(self) -> bool:
        return self._trim is not None

    def maybe_trim(self, now: float | None = None) -> bool:
        """Trim if the period has passed since the last one; True when it did."""
        if self._trim is None:
            return False
        now = self._clock() if now is None else now
        if now < self._next:
            return False
        self._next = now + self.period_s
        t0 = time.perf_counter()
        self._trim(0)
        self.last_s = time.perf_counter() - t0
        self.trims += 1
        if self.trims == 1:
            _log.debug("heap trimmed in %.2f ms (then every %.0f s)", 1e3 * self.last_s, self.period_s)
        return True
