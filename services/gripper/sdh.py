"""The SDH's line protocol, client side, over a serial port or the simulated lab.

Commands are ASCII lines ending in CR LF (115200 baud on RS232); replies echo the command
in capitals (``POS=…``), errors are ``E<n>``. Angles are degrees; axis 0 is the base
rotation, then (proximal, distal) of fingers 1, 2, 3. The tactile pads of the real hand are
read through the DSACON32m controller's own binary protocol on a second port; the
simulated lab answers a ``tactile`` line instead (see sim/hardware.py).
"""

import re
from typing import Protocol

import numpy as np
import zenoh

AXES = 7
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


class SerialLineTransport:
    """A real SDH on RS232 through pyserial."""

    def __init__(self, port: str, baudrate: int = 115200, timeout_s: float = 0.5) -> None:
        try:
            import serial
        except ImportError as error:
            raise SdhError("the sdh backend needs pyserial: pip install pyserial") from error
        try:
            self.port = serial.Serial(port, baudrate=baudrate, timeout=timeout_s)
        except serial.SerialException as error:
            raise SdhError(f"cannot open the SDH's serial port {port}: {error}") from error

    def exchange(self, line: str) -> str:
        self.port.write((line + "\r\n").encode("ascii"))
        while True:
            raw = self.port.readline()
            if not raw:
                raise SdhError(
                    f"no answer from the SDH to {line!r} (is it powered and on {self.port.port}?)"
                )
            text = raw.decode("ascii", "replace").strip()
            if text and not text.startswith("@"):  # '@' lines are the firmware's debug output
                return text

    def close(self) -> None:
        self.port.close()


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

    def close(self) -> None:
        self.transport.close()
