"""glibc heap settings for the services' processes, and handing freed heap back to the OS."""
from __future__ import annotations

import ctypes
import time

TRIM_EVERY_S = 5.0
_last_trim = -TRIM_EVERY_S

try:
    _LIBC = ctypes.CDLL("libc.so.6")
except OSError:  # not glibc
    _LIBC = None


def tune_heap() -> None:
    """Set the heap up for a service's traffic; call it when the process starts, before it
    opens a session (and so before Zenoh's threads start).

    Two arenas, not one per thread: a payload that Zenoh's threads reassemble would otherwise
    leave a thread's own arena holding pages that malloc_trim cannot return whole. Large
    buffers from the heap, and freed heap kept between messages: a batch or a chunk of
    frames is allocated, filled and freed many times a second, and with glibc's defaults
    each would be mapped and unmapped, a page fault per 4 KB. Weights and oversize payloads
    are larger than the threshold and still mapped.
    """
    if _LIBC is None:
        return
    _LIBC.mallopt(-8, 2)  # M_ARENA_MAX
    _LIBC.mallopt(-3, 4 << 20)  # M_MMAP_THRESHOLD: above the default batch and chunk
    _LIBC.mallopt(-1, 16 << 20)  # M_TRIM_THRESHOLD


def release_free_memory(now: bool = False) -> None:
    """Hand freed heap back to the OS, at most once every TRIM_EVERY_S unless ``now``:
    payloads decoded on Zenoh's threads leave glibc arenas holding tens of MB that would
    otherwise count as resident forever. Not more often: each trim costs a page fault for
    every page of free heap that is used again."""
    global _last_trim
    t = time.monotonic()
    if _LIBC is None or not (now or t - _last_trim >= TRIM_EVERY_S):
        return
    _last_trim = t
    _LIBC.malloc_trim(0)
