"""Per-reading work in blocks of readings, spread over the machine's cores.

The observation equations and the per-reading products of the normal equations are elementwise
over readings: tens of arrays of n × (2 … 36) doubles, which for a million readings do not fit any
cache, so every pass goes to memory. Done in blocks of :data:`CHUNK` readings the same work stays in
cache (about 2× faster on one core, measured on the 1,000-photograph benchmark block), and the
blocks run on a pool of threads (numpy releases the GIL in its loops). Each block writes its own
slice of arrays allocated beforehand, so the results are bitwise those of one pass.
"""
import os
from concurrent.futures import ThreadPoolExecutor

CHUNK = 1 << 15
_POOL = None


def pool():
    global _POOL
    if _POOL is None:
        _POOL = ThreadPoolExecutor(max(1, min(os.cpu_count() or 1, 8)), thread_name_prefix="bundle")
    return _POOL


def for_blocks(fn, n, chunk=CHUNK):
    """Run ``fn(a, b)`` over the blocks [a, b) of ``range(n)``; in threads when there are several."""
    cuts = list(range(0, n, chunk)) + [n]
    spans = [(a, b) for a, b in zip(cuts[:-1], cuts[1:]) if b > a]
    if len(spans) <= 1:
        for a, b in spans:
            fn(a, b)
        return
    for f in [pool().submit(fn, a, b) for a, b in spans]:
        f.result()                        # re-raises a block's exception here
