"""The gripper service: a hand's grasp and release, tactile and state on the wire."""

import contextlib
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import zenoh

from common import keys, schemas
from common.objects import DEFAULT_OBJECT, held_object
from common.service import Service
from common.session import ZenohSettings
from common.vocabulary import Grasp
from services.gripper.control import (
    OPEN_POSE_DEG,
    PINCH,
    POWER,
    RELEASE_SPEED_DEG_S,
    CommandGate,
    GraspController,
    clamp_targets,
    is_holding,
)
from services.gripper.hands import Hand
from services.gripper.sdh import SdhError
from services.gripper.tactile import StaleTactileError

LOOP_HZ = 50.0
CLOSING_SPEED_DEG_S = 60.0
OPEN_TOLERANCE_DEG = 3.0


class Gripper(Service):
    def __init__(
        self,
        robot: str,
        settings: ZenohSettings,
        *,
        hand_factory: Callable[[zenoh.Session], Hand],
        hand_name: str = "sim",
        gate: CommandGate | None = None,
        held: str = DEFAULT_OBJECT,
    ) -> None:
        super().__init__("gripper", [robot], settings)
        self.robot = robot
        self.held = held_object(held).name  # what the operator loaded, said on gripper/state
        self._hand_factory = hand_factory
        self.hand_name = hand_name
        self.gate = gate or CommandGate()
        self.commands: queue.SimpleQueue[tuple[int, schemas.GripperCommand]] = queue.SimpleQueue()
        self._pending: list[tuple[int, schemas.GripperCommand]] = []
        self.grasp: str = Grasp.OPEN
        self.holding = False
        self.controller: GraspController | None = None
        # The grasp integrates on the hand's set points, as the SDH's velocity mode does:
        # the squeeze is the set point's lead over the blocked fingers.
        self.setpoint_deg: np.ndarray | None = None
        self.released_holding = False
        self._grasp_started = False
        self.executed: list[dict[str, Any]] = []
        self._thread: threading.Thread | None = None
        self._up = False

    def setup(self) -> None:
        self.hand: Hand = self._hand_factory(self.session)
        self.tactile_pub = self.publisher(self.robot, "tactile")
        self.state_pub = self.publisher(self.robot, "gripper/state")
        self.subscribe(keys.topic_key(self.robot, "gripper/command"), self._on_command)
        self.subscribe(keys.topic_key(self.robot, "decision"), self._on_decision)
        self._thread = threading.Thread(target=self._control_loop, name="sdh-control")
        self._thread.start()

    def _on_decision(self, _key: str, decision: schemas.ReleaseDecision) -> None:
        self.gate.note_decision(decision.seq, decision.release, time.time_ns())

    def _on_command(self, key: str, command: schemas.GripperCommand) -> None:
        reason = self.gate.refuse(
            command.command, command.decision_seq, command.stamp_ns, time.time_ns(), self.holding
        )
        if reason is not None and not self.gate.awaits_decision(
            command.command, command.decision_seq, time.time_ns()
        ):
            self.reject(key, "command", f"{command.command} from {command.issuer}: {reason}")
            return
        grasp = command.command.removeprefix("grasp_")
        if command.command.startswith("grasp_") and grasp not in held_object(self.held).grasps:
            # A grasp that cannot close on this object would never halt (a book is too thin
            # for the power grasp's wrap): refused, as the hand would fail it.
            self.reject(key, "command", f"the {self.held} is not held in a {grasp} grasp")
            return
        self.commands.put((time.monotonic_ns(), command))

    def _execute(self, command: schemas.GripperCommand, angles: np.ndarray) -> None:
        name = command.command
        if name in ("grasp_power", "grasp_pinch"):
            self.controller = GraspController(POWER if name == "grasp_power" else PINCH)
            self.setpoint_deg = self.hand.targets()
            self.hand.set_speeds(np.full(7, CLOSING_SPEED_DEG_S))
            self.grasp = Grasp.CLOSING
            # A new grasp is reported as closing at least once, even one that has nothing
            # to do: a controller downstream sees where one handover ends and the next begins.
            self._grasp_started = True
        elif name in ("release", "open"):
            self.controller = None
            self.released_holding = self.holding
            target = OPEN_POSE_DEG.copy()
            target[0] = angles[0]  # the base rotation stays where it is
            target = clamp_targets(target)
            self.hand.set_speeds(np.full(7, RELEASE_SPEED_DEG_S))  # constant-speed release
            self.hand.set_targets(target)
            self.hand.move()
            self.grasp = Grasp.RELEASING
        elif name == "hold":
            self.controller = None
            self.hand.stop()
        self.executed.append(
            {
                "command": name,
                "decision_seq": command.decision_seq,
                "issuer": command.issuer,
                "stamp_ns": command.stamp_ns,
            }
        )
        self.log.info(
            "executing %s (decision %d, from %s)", name, command.decision_seq, command.issuer
        )

    def _tick(self) -> None:
        pads = self.hand.tactile()
        angles = self.hand.positions()
        stamp = time.time_ns()
        self.holding = is_holding(pads)
        while not self.commands.empty():
            self._pending.append(self.commands.get())
        self._run_pending(angles)
        if self._grasp_started:
            self._grasp_started = False
        elif self.controller is not None and self.setpoint_deg is not None:
            targets = self.controller.step(pads, self.setpoint_deg, 1.0 / LOOP_HZ)
            self.setpoint_deg = targets
            self.hand.set_targets(targets)
            self.hand.move()
            if self.controller.done:
                self.grasp = self.controller.gains.name
                self.controller = None  # halted: the hand holds its set points
        elif (
            self.grasp == Grasp.RELEASING
            and np.abs(angles[1:] - OPEN_POSE_DEG[1:]).max() <= OPEN_TOLERANCE_DEG
        ):
            self.grasp = Grasp.RELEASED if self.released_holding else Grasp.OPEN
        self.tactile_pub.publish(stamp_ns=stamp, pads=pads.tolist())
        self.state_pub.publish(
            stamp_ns=stamp,
            joints=np.radians(angles).tolist(),
            grasp=self.grasp,
            holding=self.holding,
            object=self.held,
        )

    def _run_pending(self, angles: np.ndarray) -> None:
        waiting: list[tuple[int, schemas.GripperCommand]] = []
        try:
            while self._pending:
                received, command = self._pending[0]
                # Checked again here: a command that waited out an SDH fault may be stale.
                reason = self.gate.refuse(
                    command.command,
                    command.decision_seq,
                    command.stamp_ns,
                    time.time_ns(),
                    self.holding,
                )
                if (
                    reason is not None
                    and self.gate.awaits_decision(
                        command.command, command.decision_seq, time.time_ns()
                    )
                    and time.monotonic_ns() - received < self.gate.decision_wait_ns
                ):
                    waiting.append(self._pending.pop(0))  # its decision may still come
                    continue
                if reason is not None:
                    self._pending.pop(0)
                    self.reject(
                        keys.topic_key(self.robot, "gripper/command"),
                        "command",
                        f"{command.command} from {command.issuer}: {reason}",
                    )
                    continue
                self._execute(command, angles)  # an SdhError leaves it pending
                self._pending.pop(0)
        finally:
            self._pending = waiting + self._pending

    def _control_loop(self) -> None:
        period = 1.0 / LOOP_HZ
        next_due = time.monotonic()
        failing, answered = False, False
        while not self.stop_event.is_set():
            try:
                if not self._up:
                    version = self.hand.bring_up()
                    self._up = True
                    self.log.info("the SDH (%s) is up: pose control, axes powered", version)
                self._tick()
                if failing:
                    self.log.info("the SDH answers")
                failing, answered = False, True
            except StaleTactileError as error:
                self._refuse_grasps(str(error))
                self.counters.note_error(str(error))
                if not failing:
                    (self.log.error if answered else self.log.warning)("%s; waiting", error)
                failing = True
            except SdhError as error:
                self._up = False  # brought up again once it answers: it may have restarted
                self.counters.note_error(str(error))
                if not failing:
                    # At start-up the hand may simply not be up yet; later it is a fault.
                    log = self.log.error if answered else self.log.warning
                    log("%s; retrying", error)
                failing = True
            next_due += period
            delay = next_due - time.monotonic()
            if delay < -period:
                next_due = time.monotonic()
            self.stop_event.wait(max(0.0, delay))

    def _refuse_grasps(self, why: str) -> None:
        """Grasps waiting while the pads are not known are refused: none is driven blind."""
        while not self.commands.empty():
            self._pending.append(self.commands.get())
        for entry in [e for e in self._pending if e[1].command.startswith("grasp_")]:
            self._pending.remove(entry)
            self.reject(
                keys.topic_key(self.robot, "gripper/command"),
                "command",
                f"{entry[1].command} from {entry[1].issuer}: the tactile pads are stale ({why})",
            )
        if self.controller is not None:
            self.controller = None  # a grasp under way stops where it is
            self.grasp = Grasp.OPEN
            with contextlib.suppress(SdhError):
                self.hand.stop()

    def teardown(self) -> None:
        if self._thread is not None:
            self._thread.join(timeout=3)
        hand = getattr(self, "hand", None)
        if hand is not None:
            hand.close()

    def status_extra(self) -> dict[str, Any]:
        link = getattr(getattr(self, "hand", None), "status", None)
        return {
            **({"tactile_link": link()} if link is not None else {}),
            "hand": self.hand_name,
            "grasp": self.grasp,
            "holding": self.holding,
            "object": self.held,
            "executed": self.executed[-10:],
        }
