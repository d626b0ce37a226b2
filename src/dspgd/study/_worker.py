"""Preload of the embedded cluster's workers (``distributed`` calls :func:`dask_setup`).

Ctrl-C in a terminal reaches every process of the foreground group, the embedded workers
included; they ignore it, and the client shuts them down in order after it stopped the
sweep (otherwise each worker prints its own ``KeyboardInterrupt`` traceback).
"""

from __future__ import annotations

import signal
import threading
from typing import Any


def dask_setup(worker: Any) -> None:
    """Ignore SIGINT in this worker process."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
