"""The SDH's line protocol, client side, over RS232, TCP or the simulated lab.

Commands are ASCII lines ending in CR LF (115200 baud on RS232); replies echo the command
in capitals (``POS=…``), errors are ``E<n>`` (HARDWARE.md §1). Angles are degrees; axis 0 is
the base rotation, then (proximal, distal) of fingers 1, 2, 3. The hand is brought up as
the ROS driver does it (:meth:`SdhClient.bring_up`). The tactile pads of the real hand are
read through the DSACON32m controller's own binary protocol on a second link
(services/gripper/tactile.py); the simulated lab also answers a ``tactile`` line
(sim/hardware.py).
"""

import re
import time
from typing import Protocol

import numpy as np
import zenoh

from services.gripper.links import LinkError, open_link

AXES = 7
MOTOR_CURRENT_A = 0.5  # the ROS driver's motor-on current
PADS_SHAPE = (6, 13, 6)


class SdhError(RuntimeError):
    """The hand did not answer, or answered with an error."""


class LineTransport(Protocol):
    def exchange(self, line: str) -> str: ...

    def close(self) -> None: ...


class ZenohLineTransport:
    """The simulated SDH: one query per command line on ``simhw/{robot}/sdh``."""

    def __init__(self, session: zenoh.Session, robot: str, timeout_s: float = 0.5) -> None:
        self.session, self.key, self.timeout_s = session, f"simhw/{robot}/sdh", timeout_s

    def exchange(self, line: str) -> str:
        for reply in self.session.get(self.key, payload=line, timeout=self.timeout_s):
            if reply.ok is not None:
                return reply.ok.payload.to_string()
        raise SdhError(f"no SDH answered on {self.key} within {self.timeout_s} s")

    def close(self) -> None:
        pass


class LinkLineTransport:
    """A real SDH on RS232 (pyserial) or TCP (``tcp:HOST:PORT``): one line out, one line in."""

    def __init__(self, spec: str, baudrate: int = 115200, timeout_s: float = 0.5) -> None:
        try:
            self.link = open_link(spec, baudrate=baudrate, timeout_s=0.05)
        except (LinkError, ValueError) as error:
            raise SdhError(f"cannot open the SDH's link: {error}") from error
        self.spec, self.timeout_s = spec, timeout_s
        self.buffer = b""

    def clear(self) -> None:
        """What SDHLibrary sends on opening: a blank line, then whatever is queued is dropped."""
        try:
            self.link.write(b" \r\n")
            time.sleep(0.1)
            self.link.discard_input()
        except LinkError as error:
            raise SdhError(f"the SDH's link: {error}") from error
        self.buffer = b""

    def exchange(self, line: str) -> str:
        try:
            self.link.write((line + "\r\n").encode("ascii"))
            deadline = time.monotonic() + self.timeout_s
            while True:
                end = self.buffer.find(b"\n")
                if end >= 0:
                    raw, self.buffer = self.buffer[:end], self.buffer[end + 1 :]
                    text = raw.decode("ascii", "replace").strip()
                    if text and not text.startswith("@"):  # '@': the firmware's debug output
                        return text
                    continue
                if time.monotonic() > deadline:
                    raise SdhError(
                        f"no answer from the SDH to {line!r} (is it powered and on {self.spec}?)"
                    )
                self.buffer += self.link.read()
        except LinkError as error:
            raise SdhError(f"the SDH's link: {error}") from error

    def close(self) -> None:
        self.link.close()


_VALUES = re.compile(r"^([A-Z]+)=(.*)$")


class SdhClient:
    def __init__(self, transport: LineTransport) -> None:
        self.transport = transport

    def _ask(self, line: str, expect: str) -> str:
        reply = self.transport.exchange(line)
        if reply.startswith("E") and reply[1:].isdigit():
            raise SdhError(f"SDH error {reply} for {line!r}")
        match = _VALUES.match(reply)
        if match is None or match.group(1) != expect:
            raise SdhError(f"unexpected SDH reply {reply!r} to {line!r}")
        return match.group(2)

    def _vector(self, line: str, expect: str, size: int = AXES) -> np.ndarray:
        values = np.array([float(v) for v in self._ask(line, expect).split(",")])
        if values.shape != (size,) or not np.isfinite(values).all():
            raise SdhError(f"SDH reply to {line!r} is not {size} numbers")
        return values

    def positions(self) -> np.ndarray:
        return self._vector("pos", "POS")

    def targets(self) -> np.ndarray:
        """The axes' current target angles (what ``p=`` set last)."""
        return self._vector("p", "P")

    def set_targets(self, degrees: np.ndarray) -> None:
        self._ask("p=" + ",".join(f"{v:.3f}" for v in degrees), "P")

    def set_speeds(self, degrees_per_s: np.ndarray) -> None:
        self._ask("v=" + ",".join(f"{v:.3f}" for v in degrees_per_s), "V")

    def move(self) -> float:
        return float(self._ask("m", "M"))

    def stop(self) -> None:
        reply = self.transport.exchange("stop")
        if reply != "STOP":
            raise SdhError(f"unexpected SDH reply {reply!r} to 'stop'")

    def tactile(self) -> np.ndarray:
        values = self._vector("tactile", "TACTILE", int(np.prod(PADS_SHAPE)))
        return values.astype(np.int64).reshape(PADS_SHAPE)

    def bring_up(self, current_a: float = MOTOR_CURRENT_A) -> str:
        """The hand made ready as the ROS driver does it; returns its firmware's version.

        ``stop``, the pose controller (``con=0``: ``p=`` then ``m`` moves to the targets),
        every axis's motor current, then every axis enabled. A hand already up (every axis
        powered, pose control: the service restarted, the hand did not) is left as it is,
        since ``stop`` would take its squeeze off an object it holds.
        """
        clear = getattr(self.transport, "clear", None)
        if clear is not None:
            clear()
        version = self._ask("ver", "VER")
        if self._vector("power", "POWER").all() and self._ask("con", "CON").strip() == "0":
            return version
        self.stop()
        self._ask("con=0", "CON")
        self._ask("ilim=" + ",".join(f"{current_a:.3f}" for _ in range(AXES)), "ILIM")
        self._ask("power=" + ",".join("1" for _ in range(AXES)), "POWER")
        return version

    def close(self) -> None:
        # The axes stay powered (the ROS driver unpowers them on closing): a gripper that
        # stops while it holds the object must not let it go.
        self.transport.close()
