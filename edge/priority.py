"""The tick thread's priority over the capture process's I/O threads, which the interpreter lock lacks.

Python threads share one interpreter lock and the OS cannot rank them: while the tick thread runs a tick
(from the moment its last pod sample is in to its pose handed over), every pod reader that gets a report,
the camera thread and the recorder's sender take the lock from it whenever it lets go (inside
onnxruntime, for one), and it waits for each to finish its work. Measured on the demo, those waits were
0.4 ms of a tick's latency at the median and 2-3 ms in its slowest 3 %.

So the priority is cooperative: the tick thread marks its critical section (`critical()`), and the I/O
threads call `wait()` before each piece of work: inside a critical section they sleep until it ends,
without the lock. A pod reader waits after it has read and stamped a report, so that report keeps its true
arrival time; a second report of the same pod within one section (a section is 2-5 ms, a pod reports every
5 ms) is stamped when read, after the section. The camera thread stamps a frame's detections as they come
and lifts them after the section: the tick has taken its keypoints from the mailbox when its section
begins, so a frame coming during it is not its input anyway. `max_wait_s` bounds the wait, so a tick that
never ends cannot stop capture. One per process, `TICK_PRIORITY`, as there is one interpreter lock per
process.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager


class TickPriority:
    """See the module docstring. `critical()` on the tick thread; `wait()` on I/O threads."""

    def __init__(self, max_wait_s: float = 0.05) -> None:
        self.max_wait_s = max_wait_s
        self._idle = threading.Event()
        self._idle.set()
        self.deferred = 0  # waits that found a critical section (a diagnostic count)

    @contextmanager
    def critical(self) -> Iterator[None]:
        """The tick thread's critical section: I/O threads calling `wait()` meanwhile sleep until it ends."""
        self._idle.clear()
        try:
            yield
        finally:
            self._idle.set()

    @property
    def in_critical(self) -> bool:
        return not self._idle.is_set()

    def wait(self) -> None:
        """An I/O thread's yield: returns at once outside a critical section, else when it ends (at most
        `max_wait_s`)."""
        if not self._idle.is_set():
            self.deferred += 1
            self._idle.wait(self.max_wait_s)


TICK_PRIORITY = TickPriority()
