"""Durations of recurring work in a real-time loop, and the estimate a deadline plans with."""

from __future__ import annotations

import collections


class RecentTimes(collections.deque):
    """The last `size` measured durations (seconds) of one recurring piece of work.

    `median()` is the estimate of the next one: the lower median, 0 before any, so that one pause of
    the machine (measured on the development VM: 60 ms inside a 0.5 ms post-processing) does not
    move it, as the last value alone would.
    """

    def __init__(self, size: int = 15):
        super().__init__(maxlen=size)

    def median(self) -> float:
        times = sorted(self)
        return times[(len(times) - 1) // 2] if times else 0.0
