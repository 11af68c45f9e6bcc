"""A token bucket: at most ``rate`` events a second, ``burst`` at once (wall or simulated clock,
the caller's). Used for refusal texts (fc/commander.py) and per-peer admission (GCS link)."""
from __future__ import annotations


class TokenBucket:
    __slots__ = ("rate", "burst", "tokens", "t")

    def __init__(self, rate: float, burst: float, t: float = 0.0):
        self.rate = rate  # tokens per second
        self.burst = burst  # bucket size
        self.tokens = burst
        self.t = t  # s, time of the last refill

    def take(self, now: float) -> bool:
        """Refill for the time since the last call, then take one token if there is one."""
        tk = self.tokens + (now - self.t) * self.rate
        self.t = now
        if tk > self.burst:
            tk = self.burst
        if tk < 1.0:
            self.tokens = tk
            return False
        self.tokens = tk - 1.0
        return True
