"""A device's clock mapped onto the host's, for devices that stamp their own samples.

The host receives a sample some latency after the device stamped it, never before, so the
smallest host-minus-device difference over the last ``window`` samples bounds the offset
between the two clocks: the sample that came through fastest sets it, and the window lets
the estimate follow the clocks' drift. Used by the gripper (the DSACON32m's millisecond
counter) and the robot bridge (a RealSense's hardware clock, when its global time is off;
the arm's clock, onto which a camera without a clock of its own is put).
"""

import collections
import threading


class ClockMap:
    """``window``: the most samples the estimate keeps; ``span_ns``: also only those received
    within this of the newest, for a device clock that may stall and catch up (a simulated
    world's on a loaded host). Without it the samples from before a stall hold the offset
    at its old value until ``window`` new ones have come: the device's times after the
    stall are put too early on the host's clock, and a host time (a camera frame's receipt)
    too late on the device's.
    """

    def __init__(self, window: int = 90, span_ns: int | None = None) -> None:
        if window < 1 or (span_ns is not None and span_ns < 0):
            raise ValueError("a clock map's window is at least 1 and its span at least 0 ns")
        self.span_ns = span_ns
        # (received_ns, host minus device) per sample, the newest last
        self.samples: collections.deque[tuple[int, int]] = collections.deque(maxlen=window)
        # The device's samples and the readers of the offset (the bridge's camera) are on
        # different threads, and the minimum is taken over the samples in Python.
        self._lock = threading.Lock()

    def stamp(self, device_ns: int, received_ns: int) -> int:
        """``device_ns`` on the host's clock."""
        with self._lock:
            self.samples.append((received_ns, received_ns - device_ns))
            if self.span_ns is not None:
                while received_ns - self.samples[0][0] > self.span_ns:
                    self.samples.popleft()
            return device_ns + min(offset for _, offset in self.samples)

    def offset_ns(self) -> int | None:
        """Host minus device, as estimated now (None before any sample)."""
        with self._lock:
            return min(offset for _, offset in self.samples) if self.samples else None

    def reset(self) -> None:
        """The device restarted: its clock starts afresh."""
        with self._lock:
            self.samples.clear()
