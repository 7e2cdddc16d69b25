"""A child of ``uavris up`` ends with its parent, however the parent ends.

``--exit-with-parent`` processes (router, nodes, gateway) poll ``os.getppid()`` and stop
cleanly when it changes (the parent died and the child was re-parented). On Linux they
also ask the kernel, with ``prctl(PR_SET_PDEATHSIG, SIGTERM)``, to be sent SIGTERM the
moment the parent dies, so even a SIGKILLed launcher leaves nothing behind for long. The
signal fires when the parent *thread* that forked us exits: ``uavris up`` starts and
restarts its children from its main thread, which lives as long as the process.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
import signal
import sys

log = logging.getLogger(__name__)

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def die_with_parent(parent_pid: int | None = None) -> bool:
    """Ask for SIGTERM when the parent dies; True if the kernel took the request.

    ``parent_pid``: the parent seen at start (default: now); if it is already gone
    (the parent died before we got here), SIGTERM is sent to ourselves at once.
    """
    parent = os.getppid() if parent_pid is None else parent_pid
    taken = False
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
            taken = libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) == 0
        except (OSError, AttributeError):  # no libc prctl: polling still works
            log.debug("prctl(PR_SET_PDEATHSIG) not available", exc_info=True)
    if os.getppid() != parent:
        os.kill(os.getpid(), signal.SIGTERM)
    return taken
