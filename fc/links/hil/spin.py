"""SpinWait: ``--spin-us`` on either side of the lockstep (fc --sitl, sim-bridge): read the HIL
socket without blocking, again and again, for up to N us of wall time before the caller blocks. A
datagram from the peer on another CPU then costs no wake-up; on one shared CPU the spin only
delays the peer (docs/BENCHMARKS.md, "--spin-us": measured cost)."""
from __future__ import annotations

import socket
import time
from collections.abc import Callable

_DONTWAIT = getattr(socket, "MSG_DONTWAIT", 0)
_perf_ns = time.perf_counter_ns


class SpinWait:
    """``recv(recvfrom)`` -> (data, addr), or (None, None) when nothing came within ``us``;
    ``hits`` / ``misses`` count both outcomes (the --stats-file's ``spin``)."""

    __slots__ = ("us", "ns", "hits", "misses")

    def __init__(self, us: int):
        self.us = max(0, int(us))
        self.ns = self.us * 1000
        self.hits = 0
        self.misses = 0

    def recv(self, recvfrom: Callable) -> tuple:
        pc = _perf_ns
        end = pc() + self.ns
        while True:
            try:
                got = recvfrom(65535, _DONTWAIT)
            except OSError:
                if pc() < end:
                    continue
                self.misses += 1
                return None, None
            self.hits += 1
            return got

    def stats(self) -> dict:
        return {"us": self.us, "hits": self.hits, "misses": self.misses}
