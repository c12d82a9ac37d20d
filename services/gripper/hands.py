"""Hands: what the gripper service drives, picked by name (``--hand``).

A :class:`Hand` is a 7-axis hand in degrees (axis 0 the base rotation, then proximal and
distal of fingers 1, 2, 3) with tactile pads: positions, targets, speeds, a move to the
targets, a stop, and the pads' pressures (6 × 13 × 6 cells, 0…4095). The SDH client
(:class:`~services.gripper.sdh.SdhClient`) implements it over either transport. Backends:
``sim`` (the simulated lab's SDH, ``simhw/{robot}/sdh``) and ``sdh`` (a real SDH on RS232).
A hand that cannot be reached raises :class:`~services.gripper.sdh.SdhError`.
"""

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import zenoh

from common.flags import setting
from common.registry import NoSettings, Registry
from services.gripper.sdh import SdhClient, SerialLineTransport, ZenohLineTransport


class Hand(Protocol):
    def positions(self) -> np.ndarray: ...

    def targets(self) -> np.ndarray: ...

    def set_targets(self, degrees: np.ndarray) -> None: ...

    def set_speeds(self, degrees_per_s: np.ndarray) -> None: ...

    def move(self) -> float: ...

    def stop(self) -> None: ...

    def tactile(self) -> np.ndarray: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class HandContext:
    """What a hand may use of the service: its session and its robot."""

    session: zenoh.Session
    robot: str


@dataclass(frozen=True)
class SdhConfig:
    port: str = setting("/dev/ttyUSB0", "the SDH's RS232 port", env="SDH_PORT", aliases=("--port",))
    baudrate: int = setting(115200, "the SDH's baud rate", aliases=("--baudrate",))

    def __post_init__(self) -> None:
        if not self.port:
            raise ValueError("the sdh port must not be empty")
        if self.baudrate <= 0:
            raise ValueError(f"the sdh baud rate must be positive, got {self.baudrate}")


HANDS: Registry[Hand] = Registry("hand")
HANDS.register(
    "sim",
    "the simulated lab's SDH (handover world)",
    NoSettings,
    lambda _config, context: SdhClient(ZenohLineTransport(context.session, context.robot)),
)
HANDS.register(
    "sdh",
    "a Schunk SDH on RS232 (pyserial)",
    SdhConfig,
    lambda config, _context: SdhClient(SerialLineTransport(config.port, config.baudrate)),
)
