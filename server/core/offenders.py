"""A tarpit for clients that keep sending invalid localize requests.

A robot with a bug, or a hostile client, that posts bad requests in a loop (a 6000 x 6000 PNG
refused from its header, a malformed camera) is answered in a millisecond each time and comes
straight back: 8 such clients on loopback sent ~180 requests/s, and parsing their bodies on the
event loop took the interpreter from the engine (a normal robot's p95 x4.2 with 2 idle cores,
bench/reliability.py --issue17). The defence is the one sshd and fail2ban use: count the
invalid answers per (API key, client address) with an exponential decay, and once a client is
over ``after`` of them, delay each further invalid answer by ``delay_s`` (an ``asyncio.sleep``:
no CPU, no slot, no worker). Valid requests are never delayed, also from the same client: a
robot sharing a key with a broken one keeps its latency. ``delay_s`` 0 switches it off.
"""
from __future__ import annotations

import math
import threading
import time
from collections import OrderedDict
from typing import Callable, Hashable

#: the count's decay time: an offender that stops for ~3 windows is forgiven
WINDOW_S = 10.0
#: clients remembered at once (the least recently seen is forgotten first)
MAX_TRACKED = 10_000


class RepeatOffenders:
    def __init__(self, after: int, delay_s: float, clock: Callable[[], float] = time.monotonic):
        self.after = after
        self.delay_s = delay_s
        self.clock = clock
        self._counts: OrderedDict[Hashable, tuple[float, float]] = OrderedDict()
        self._lock = threading.Lock()

    def invalid(self, who: Hashable) -> float:
        """Record one invalid answer to ``who`` -> seconds to wait before sending it."""
        if self.delay_s <= 0:
            return 0.0
        now = self.clock()
        with self._lock:
            count, last = self._counts.pop(who, (0.0, now))
            count = count * math.exp(-(now - last) / WINDOW_S) + 1.0
            self._counts[who] = (count, now)
            while len(self._counts) > MAX_TRACKED:
                self._counts.popitem(last=False)
        return self.delay_s if count > self.after else 0.0

    def count(self, who: Hashable) -> float:
        """The decayed number of invalid answers ``who`` got (for tests and logs)."""
        with self._lock:
            count, last = self._counts.get(who, (0.0, self.clock()))
        return count * math.exp(-(self.clock() - last) / WINDOW_S)
