"""Clean stop on SIGINT / SIGTERM for both processes (``fc --sitl`` and ``sim-bridge``)."""
from __future__ import annotations

import socket


class StopFlag:
    """SIGINT / SIGTERM set ``.set`` and wake a select() through a socketpair (signal.set_wakeup_fd),
    so an event loop blocked in select returns at once instead of after its timeout."""

    def __init__(self) -> None:
        import signal

        self.set = False
        self.signum = 0
        self._r, self._w = socket.socketpair()
        self._r.setblocking(False)
        self._w.setblocking(False)
        self._old = {}
        self._old_wakeup = signal.set_wakeup_fd(self._w.fileno())
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._handler)

    def _handler(self, signum, frame) -> None:  # noqa: ARG002
        self.set = True
        self.signum = signum

    def fileno(self) -> int:
        return self._r.fileno()

    def drain(self) -> None:
        try:
            while self._r.recv(256):
                pass
        except (BlockingIOError, InterruptedError, OSError):
            pass

    def close(self) -> None:
        """Stop waking through the socketpair. The handlers stay installed (a second Ctrl-C during
        shutdown must not become a KeyboardInterrupt traceback)."""
        import signal

        try:
            signal.set_wakeup_fd(self._old_wakeup)
        except (ValueError, OSError):
            pass
        self._r.close()
        self._w.close()
