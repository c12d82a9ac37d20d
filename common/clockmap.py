"""A device's clock mapped onto the host's, for devices that stamp their own samples.

The host receives a sample some latency after the device stamped it, never before, so the
smallest host-minus-device difference over the last ``window`` samples bounds the offset
between the two clocks: the sample that came through fastest sets it, and the window lets
the estimate follow the clocks' drift. Used by the gripper (the DSACON32m's millisecond
counter) and the robot bridge (a RealSense's hardware clock, when its global time is off;
the arm's clock, onto which a camera without a clock of its own is put).
"""

import collections


class ClockMap:
    def __init__(self, window: int = 90) -> None:
        self.offsets: collections.deque[int] = collections.deque(maxlen=window)

    def stamp(self, device_ns: int, received_ns: int) -> int:
        """``device_ns`` on the host's clock."""
        self.offsets.append(received_ns - device_ns)
        return device_ns + min(self.offsets)

    def offset_ns(self) -> int | None:
        """Host minus device, as estimated now (None before any sample)."""
        return min(self.offsets) if self.offsets else None

    def reset(self) -> None:
        """The device restarted: its clock starts afresh."""
        self.offsets.clear()
