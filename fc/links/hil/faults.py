"""A lossy HIL link, for testing the lockstep's recovery (``sim-bridge --link-loss P --link-dup P``).

:class:`FaultyLink` wraps the simulator's UDP link: each datagram it sends or receives is dropped
with probability ``loss`` and (when not dropped) duplicated with probability ``dup``, from one
seeded ``random.Random`` (the same seed gives the same faults in the same order of datagrams).
Duplicates are delivered at once after the original, as a duplicating router does. Everything
else of the link (codec, peer, events, sockets) is the wrapped link's own.
"""
from __future__ import annotations

import random

from .transports import HilLink


class FaultyLink:
    """``link`` with seeded datagram loss and duplication both ways (see the module docstring).
    Counters: ``tx_dropped``, ``tx_duplicated``, ``rx_dropped``, ``rx_duplicated``."""

    def __init__(self, link: HilLink, loss: float = 0.0, dup: float = 0.0, seed: int | str = 0):
        if not (0.0 <= loss < 1.0 and 0.0 <= dup <= 1.0):
            raise ValueError(f"loss must be in [0, 1) and dup in [0, 1], got {loss}, {dup}")
        self.link = link
        self.loss = float(loss)
        self.dup = float(dup)
        self.seed = seed
        self._rng = random.Random(f"hil-link-faults:{seed}")
        self.tx_dropped = 0
        self.tx_duplicated = 0
        self.rx_dropped = 0
        self.rx_duplicated = 0

    _OWN = frozenset(("link", "loss", "dup", "seed", "_rng", "tx_dropped", "tx_duplicated", "rx_dropped",
                      "rx_duplicated"))

    def __getattr__(self, name: str):  # everything not overridden below: the wrapped link's
        return getattr(self.__dict__["link"], name)

    def __setattr__(self, name: str, value) -> None:
        if name in FaultyLink._OWN:
            object.__setattr__(self, name, value)
        else:  # the link's own state (peer_sysid, ...) stays on the link
            setattr(self.link, name, value)

    # -- the faults ----------------------------------------------------------------------------------
    def send_bytes(self, buf: bytes) -> bool:
        r = self._rng.random
        if r() < self.loss:
            self.tx_dropped += 1
            return True  # gone on the way: the sender cannot tell
        ok = self.link.send_bytes(buf)
        if r() < self.dup:
            self.tx_duplicated += 1
            self.link.send_bytes(buf)
        return ok

    def send(self, msg) -> bool:
        return self.send_bytes(self.link.codec.pack(msg))

    def _rx(self, msgs):
        if not msgs:
            return msgs
        out = []
        r = self._rng.random
        for item in msgs:
            if r() < self.loss:
                self.rx_dropped += 1
                continue
            out.append(item)
            if r() < self.dup:
                self.rx_duplicated += 1
                out.append(item)
        return out

    def recv(self, limit: int = 0) -> list:
        return self._rx(self.link.recv(limit))

    def recv1(self, *flags):
        return self._rx(self.link.recv1(*flags))

    def stats(self) -> dict:
        return {"loss": self.loss, "dup": self.dup, "seed": self.seed, "tx_dropped": self.tx_dropped,
                "tx_duplicated": self.tx_duplicated, "rx_dropped": self.rx_dropped,
                "rx_duplicated": self.rx_duplicated}


__all__ = ["FaultyLink"]
