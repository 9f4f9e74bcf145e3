"""Child processes of the server end with it: a killed server (SIGKILL, no shutdown code) must
not leave identification workers, parsers or the predictor's worker running on their own."""
from __future__ import annotations

import os
import threading
import time


def _watch_parent(parent_pid: int) -> None:
    while True:
        if os.getppid() != parent_pid:
            os._exit(3)
        time.sleep(0.5)


def watch_parent_thread(parent_pid: int) -> None:
    """Start a daemon thread that ends this (child) process when its parent has died."""
    threading.Thread(target=_watch_parent, args=(parent_pid,), daemon=True).start()
