"""Hands: what the gripper service drives, picked by name (``--hand``).

A :class:`Hand` is a 7-axis hand in degrees (axis 0 the base rotation, then proximal and
distal of fingers 1, 2, 3) with tactile pads: positions, targets, speeds, a move to the
targets, a stop, and the pads' pressures (6 × 13 × 6 cells, 0…4095). Backends: ``sim``
(the simulated lab's SDH, ``simhw/{robot}/sdh``, its pads from the same line) and ``sdh``
(a real SDH: its line protocol on ``--port``, its pads from the DSACON32m on
``--tactile-port``; each a serial device or ``tcp:HOST:PORT``). Both are brought up as the
ROS driver does it (:meth:`Hand.bring_up`, called by the service once the hand answers). A
hand that cannot be reached raises :class:`~services.gripper.sdh.SdhError`, and so does
:meth:`Hand.tactile` while the pads' newest frame is stale.
"""

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import zenoh

from common.flags import setting
from common.registry import NoSettings, Registry
from services.gripper.sdh import LinkLineTransport, SdhClient, ZenohLineTransport
from services.gripper.tactile import DsaconTactile


class Hand(Protocol):
    def bring_up(self) -> str: ...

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
    port: str = setting(
        "/dev/ttyUSB0", "the SDH's link (a serial device or tcp:HOST:PORT)", env="SDH_PORT",
        aliases=("--port",),
    )  # fmt: skip
    tactile_port: str = setting(
        "/dev/ttyUSB1",
        "the DSACON32m tactile controller's link (a serial device or tcp:HOST:PORT)",
        env="SDH_TACTILE_PORT",
        aliases=("--tactile-port",),
    )
    baudrate: int = setting(115200, "the baud rate of both serial links", aliases=("--baudrate",))
    tactile_fps: int = setting(30, "tactile frames a second (at most 30)")

    def __post_init__(self) -> None:
        if not self.port or not self.tactile_port:
            raise ValueError("the sdh hand needs --port and --tactile-port")
        if self.port == self.tactile_port:
            raise ValueError("the SDH and its DSACON32m are two links: --port != --tactile-port")
        if self.baudrate <= 0:
            raise ValueError(f"the sdh baud rate must be positive, got {self.baudrate}")
        if not 0 < self.tactile_fps <= 30:
            raise ValueError(f"the DSACON32m streams 1–30 frames a second, not {self.tactile_fps}")


class SdhHand:
    """The real SDH: motion on its line, the pads from its tactile controller's stream."""

    def __init__(self, motion: SdhClient, pads: DsaconTactile) -> None:
        self.motion, self.pads = motion, pads
        self.positions, self.targets = motion.positions, motion.targets
        self.set_targets, self.set_speeds = motion.set_targets, motion.set_speeds
        self.move, self.stop = motion.move, motion.stop
        self.bring_up = motion.bring_up

    def tactile(self) -> np.ndarray:
        return self.pads.pads()

    def status(self) -> dict[str, object]:
        """The tactile link's counters, for the service's status."""
        return self.pads.status()

    def close(self) -> None:
        self.pads.close()
        self.motion.close()


def _real_sdh(config: SdhConfig) -> SdhHand:
    motion = SdhClient(LinkLineTransport(config.port, config.baudrate))
    pads = DsaconTactile(config.tactile_port, baudrate=config.baudrate, fps=config.tactile_fps)
    return SdhHand(motion, pads)


HANDS: Registry[Hand] = Registry("hand")
HANDS.register(
    "sim",
    "the simulated lab's SDH (handover world)",
    NoSettings,
    lambda _config, context: SdhClient(ZenohLineTransport(context.session, context.robot)),
)
HANDS.register(
    "sdh",
    "a Schunk SDH and its DSACON32m (pyserial, or TCP)",
    SdhConfig,
    lambda config, _context: _real_sdh(config),
)
