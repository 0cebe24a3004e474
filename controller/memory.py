"""Memory policy of the long-running cell process (glibc malloc arenas).

A cell runs for weeks.  Every fault, reconnect and camera retry starts short-lived
threads, and glibc gives each new thread its own malloc arena (up to 8 per core);
freed memory stays in those arenas, so the resident set grows with the number of
faulted cycles although Python frees everything (docs/RELIABILITY.md, bug 6: a
38-cycle soak with frequent faults grew 45 MB by default and shrank 34 MB with
``MALLOC_ARENA_MAX=2``).  :func:`limit_malloc_arenas` sets the same limit from inside
the process, before the cell starts its threads.
"""

from __future__ import annotations

import ctypes
import logging
import os
import sys

log = logging.getLogger(__name__)

M_ARENA_MAX = -8          # glibc <malloc.h>
DEFAULT_ARENAS = 2
ENV = "CELLCTL_MALLOC_ARENA_MAX"


def limit_malloc_arenas(arenas: int | None = None) -> int:
    """Cap glibc's malloc arenas for this process; returns the cap set, or 0 if none.

    Parameters
    ----------
    arenas : int, optional
        The cap.  Default: ``$CELLCTL_MALLOC_ARENA_MAX`` if set (``0`` leaves glibc's
        default), else 2.  Nothing is changed when ``MALLOC_ARENA_MAX`` is already in the
        environment (glibc read it at start), off Linux, or without glibc's ``mallopt``.
    """
    if arenas is None:
        raw = os.environ.get(ENV, "").strip()
        try:
            arenas = int(raw) if raw else DEFAULT_ARENAS
        except ValueError:
            log.warning("%s=%r is not a whole number; using %d", ENV, raw, DEFAULT_ARENAS)
            arenas = DEFAULT_ARENAS
    if arenas <= 0 or os.environ.get("MALLOC_ARENA_MAX") or not sys.platform.startswith("linux"):
        return 0
    try:
        libc = ctypes.CDLL("libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):      # musl or another libc: nothing to cap
        return 0
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return int(arenas) if mallopt(M_ARENA_MAX, int(arenas)) == 1 else 0


_malloc_trim = None


def trim_heap() -> bool:
    """Give the heap's free pages back to the system (glibc ``malloc_trim(0)``).

    Called by the cell after each cycle is logged: a cycle's frames (tens of MB at
    5 MP) are freed by then, and without a trim glibc keeps their pages resident in
    whichever arena the frame was allocated.  Returns True when memory was released;
    False where there is no glibc.
    """
    global _malloc_trim
    if _malloc_trim is None:
        try:
            fn = ctypes.CDLL("libc.so.6").malloc_trim
            fn.argtypes, fn.restype = (ctypes.c_size_t,), ctypes.c_int
            _malloc_trim = fn
        except (OSError, AttributeError):
            _malloc_trim = False
    return bool(_malloc_trim and _malloc_trim(0))
