"""The project's one way to start a pool of worker processes (the benchmark's Python laws,
the batch's Python controllers, a study's chunks): workers that end with the process that
started them.

A :class:`~concurrent.futures.ProcessPoolExecutor`'s workers hold their own end of the task
pipe open, so when the parent is killed with SIGKILL (no clean-up runs) they wait for work
forever; each worker here watches its parent and leaves when it is gone.
"""

from __future__ import annotations

import os
import threading
import time
from concurrent.futures import ProcessPoolExecutor

__all__ = ["worker_pool"]

#: How often a worker looks whether its parent is still there, s.
_WATCH_S = 0.5


def _exit_with_parent(parent_pid: int) -> None:
    """A pool worker's initializer: end the worker when ``parent_pid`` is no longer its
    parent (the parent is gone)."""

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(_WATCH_S)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def worker_pool(max_workers: int) -> ProcessPoolExecutor:
    """A process pool of ``max_workers`` workers that end with this process."""
    return ProcessPoolExecutor(max_workers=max_workers, initializer=_exit_with_parent,
                               initargs=(os.getpid(),))
