"""Work in worker processes that end with the command.

An error, or an interrupt sent to this process alone (SIGINT, or SIGTERM from a supervisor or `timeout`),
terminates the workers at once instead of waiting for their queued tasks; Ctrl-C in a terminal, which
signals the whole process group, is handled by this process alone for the same reason.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import itertools
import multiprocessing
import signal
from typing import Callable, Iterable, Iterator

from mcaplace.errors import McaplaceError


def _worker_start(initializer, initargs) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # the parent handles interrupts and ends the pool
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # not the parent's handler, inherited by fork
    if initializer is not None:
        initializer(*initargs)


def keep_freed_memory() -> None:
    """Let this process reuse the large blocks it frees instead of handing them back to the system (glibc
    serves blocks above 32 MB with mmap and unmaps them when freed, so every new kernel matrix of a grid
    search was fresh pages, faulted in one by one: a fifth of a training worker's time went to the kernel).
    For worker processes, whose memory goes back with them; elsewhere than glibc, nothing happens."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return
    M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
    mallopt(M_MMAP_THRESHOLD, 1 << 30)  # glibc's largest: blocks up to 1 GiB come from the heap
    mallopt(M_TRIM_THRESHOLD, 1 << 30)


def process_map(fn: Callable, items: Iterable, jobs: int, initializer: Callable | None = None,
                initargs: tuple = (), chunksize: int = 1) -> Iterator:
    """fn(item) for every item in `jobs` worker processes, yielded in order. Large `initargs` (e.g. the
    training features) reach the workers by fork, without being copied through a pipe."""
    # The pool starts here, not at the first result: forked before the caller starts threads (progress bars).
    pool = multiprocessing.get_context("fork").Pool(jobs, _worker_start, (initializer, initargs))
    return _results(pool, fn, items, chunksize)


def _results(pool, fn, items, chunksize) -> Iterator:
    try:
        # Chunks by hand: the pool's own chunked imap is a plain generator, without a timeout.
        results = pool.imap(functools.partial(_each, fn), _chunks(items, chunksize))
        # A worker killed from outside (SIGKILL: the OOM killer) takes its task with it and the pool would
        # wait for it for ever: while results are slow to come, look for workers that died by a signal.
        seen = list(pool._pool)
        while True:
            try:
                yield from results.next(timeout=WATCH_SECONDS)
            except StopIteration:
                break
            except multiprocessing.TimeoutError:
                seen += [p for p in pool._pool if p not in seen]
                dead = [p for p in seen if p.exitcode is not None and p.exitcode < 0]
                if dead:
                    raise McaplaceError(None, f"a worker process was killed ({_signal_name(-dead[0].exitcode)}; out "
                                              "of memory?); nothing was written") from None
        pool.close()
    except BaseException:
        pool.terminate()
        raise
    finally:
        pool.join()


WATCH_SECONDS = 1.0  # how often a waiting pool checks for killed workers


def _each(fn: Callable, chunk: list) -> list:
    return [fn(item) for item in chunk]


def _chunks(items: Iterable, size: int) -> Iterator[list]:
    items = iter(items)
    while chunk := list(itertools.islice(items, max(1, size))):
        yield chunk


def _signal_name(number: int) -> str:
    try:
        return signal.Signals(number).name
    except ValueError:
        return f"signal {number}"
