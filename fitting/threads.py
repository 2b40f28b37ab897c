"""Drapes solved at once: a fit's independent drapes (its terms, the uncertainty's points,
the repeats of a Cusick test) on several threads.

A settle spends most of its time in XLA programs and in the sparse factorisation, outside
Python's lock, on about one core: two Cusick drapes solved at once on this 2-core machine
took 4.2 s against 6.3 s one after the other."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor

import jax


def default_threads() -> int:
    """Drapes a fit solves at once by default: the cores this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def each(fn: Callable, items: Iterable, threads: int = 1) -> list:
    """[fn(item) for item in items], on up to `threads` threads at once, in order.

    Each call is the same pure function of its item whatever runs beside it, so the
    results do not depend on `threads`. The calling thread's default device is kept in the
    others (jit keys its caches on it)."""
    items = list(items)
    threads = min(int(threads), len(items))
    if threads <= 1:
        return [fn(item) for item in items]
    device = jax.config.jax_default_device

    def run(item):
        with jax.default_device(device):
            return fn(item)

    with ThreadPoolExecutor(threads, thread_name_prefix="clothjax-fit") as pool:
        return list(pool.map(run, items))


__all__ = ["default_threads", "each"]
