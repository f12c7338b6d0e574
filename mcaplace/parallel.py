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
import multiprocessing.pool
import os
import signal
import threading
from typing import Callable, Iterable, Iterator

from mcaplace.errors import McaplaceError


def cores() -> int:
    """Cores this process may use (the affinity mask, not the machine's count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


def _worker_start(initializer, initargs) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # the parent handles interrupts and ends the pool
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # not the parent's handler, inherited by fork
    _end_with_parent()
    if initializer is not None:
        initializer(*initargs)


def _end_with_parent() -> None:
    """Linux: this worker is killed when the process that started it ends, however it ends (SIGKILL
    included), instead of staying behind, an orphan waiting for tasks for ever. Elsewhere, nothing."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        PR_SET_PDEATHSIG = 1
        libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):
        pass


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


class _WatchedPool(multiprocessing.pool.Pool):
    """A pool that keeps every worker process it starts. Its workers never exit of their own accord (no
    task limit), so one that has an exit code while results are awaited died, and took its task with it:
    the pool would start another in its place and wait for the lost task for ever. The pool's own list
    forgets a dead worker within 0.1 s, before a look at it could see it (a worker killed as it starts)."""

    def __init__(self, *args, **kwargs):
        self.started: list = []
        super().__init__(*args, **kwargs)

    def Process(self, ctx, *args, **kwargs):  # noqa: N802 - the name Pool calls
        process = ctx.Process(*args, **kwargs)
        self.started.append(process)
        return process


def process_map(fn: Callable, items: Iterable, jobs: int, initializer: Callable | None = None,
                initargs: tuple = (), chunksize: int = 1) -> Iterator:
    """fn(item) for every item in `jobs` worker processes, yielded in order. Large `initargs` (e.g. the
    training features) reach the workers by fork, without being copied through a pipe."""
    # The pool starts here, not at the first result: forked before the caller starts threads (progress bars).
    pool = _WatchedPool(jobs, _worker_start, (initializer, initargs), context=multiprocessing.get_context("fork"))
    return _results(pool, fn, items, chunksize)


def _results(pool, fn, items, chunksize) -> Iterator:
    try:
        # Chunks by hand: the pool's own chunked imap is a plain generator, without a timeout.
        results = pool.imap(functools.partial(_each, fn), _chunks(items, chunksize))
        # A worker killed from outside (SIGKILL: the OOM killer) may take its task with it, and the pool would
        # wait for it for ever: at every result, and while results are slow to come, look for workers that
        # died (_WatchedPool). One that died with no task on it ends the command too, whenever it died: the
        # same fault, the same answer.
        while True:
            try:
                chunk = results.next(timeout=WATCH_SECONDS)
            except StopIteration:
                break
            except multiprocessing.TimeoutError:
                chunk = ()
            dead = [p.exitcode for p in pool.started if p.exitcode is not None]
            if dead:
                how = _signal_name(-dead[0]) + "; out of memory?" if dead[0] < 0 else f"exit status {dead[0]}"
                raise McaplaceError(None, f"a worker process was killed ({how}); nothing was written") from None
            yield from chunk
        pool.close()
    except BaseException:
        _end(pool)
        raise
    pool.join()


WATCH_SECONDS = 1.0  # how often a waiting pool checks for killed workers
END_SECONDS = 2.0  # how long the pool's own terminate may take before its workers are killed


def _end(pool: _WatchedPool) -> None:
    """End the pool at once. Its own terminate first drains the task queue under the queue's lock, and an
    idle worker holds that lock while it waits for a task: a worker killed then (as it starts) leaves it
    held, and terminate (and any join) would wait for ever. So terminate runs in a thread of its own for at
    most END_SECONDS (it stops the pool from starting workers first), and the workers still alive are then
    killed; the blocked thread is a daemon and ends with the process."""
    ender = threading.Thread(target=pool.terminate, name="mcaplace-pool-end", daemon=True)
    ender.start()
    ender.join(END_SECONDS)
    if not ender.is_alive():
        pool.join()
        return
    for process in pool.started:
        if process.exitcode is None:
            process.kill()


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
