"""The trainer's wall-time accounting: one context manager per part of a run (``WALL_PARTS``), summed
into ``Clock.parts`` (what ``timing.json`` holds). TorchRL's ``timeit`` does the same into one
process-wide registry; a clock of its own per run keeps two runs in one process (the tests, a
population's benchmark) apart, and it times with ``time.perf_counter``."""

from __future__ import annotations

import time
from contextlib import contextmanager

from ..params import WALL_PARTS


class Clock:
    def __init__(self):
        self.parts: dict[str, float] = dict.fromkeys(WALL_PARTS, 0.0)

    @contextmanager
    def __call__(self, part: str):
        """``with clock("update"): ...`` adds the block's wall time to ``parts[part]``."""
        t = time.perf_counter()
        try:
            yield
        finally:
            self.parts[part] = self.parts.get(part, 0.0) + time.perf_counter() - t

    def timed(self, iterable, part: str):
        """``iterable``'s items, the time spent producing each added to ``parts[part]`` (a collector's
        batches: the time of ``next`` is the collection)."""
        it = iter(iterable)
        while True:
            with self(part):
                try:
                    item = next(it)
                except StopIteration:
                    return
            yield item

    def once(self, part: str, seconds: float) -> None:
        """Record ``seconds`` under ``part`` the first time only (the first update: torch.compile's)."""
        self.parts.setdefault(part, seconds)
