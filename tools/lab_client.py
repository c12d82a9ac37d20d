"""The simulated lab as the study's runners see it over Zenoh: one robot's gripper state and
release decisions, status queries, a grasp commanded and waited for, a trial's set-up.

``handover experiment`` (tools/experiment.py), the adversarial scenarios in the world
(tools/scenario_world.py), the chaos study and the tests drive the world through a
:class:`Lab`: it commands the gripper like any Zenoh client (PROTOCOL.md) and records what
it hears to the trial's MCAP file while one is open.
"""

import json
import logging
import threading
import time
from typing import Any

import zenoh

from common import keys, schemas
from common.mcap_io import RecordingWriter

log = logging.getLogger("handover.experiment")
PIPELINE = ("world", "robot_bridge", "gripper", "torque_classifier", "fingertip_detector")
# After a release decision, how long the next set-up waits for the gripper to act on it. A
# release command travels apart from its decision and may wait 250 ms for it at the gripper;
# one carried out after the world's reset drops the next trial's bottle. Past this the
# command is stale (the gripper's gate refuses commands 500 ms old), so none can come.
LET_GO_WAIT_S = 2.0


class Lab:
    """The experimenter's view of the running pipeline: trial control, state, recording."""

    def __init__(self, session: zenoh.Session, robot: str) -> None:
        self.session = session
        self.robot = robot
        self.prefix = keys.robot_prefix(robot)
        self.lock = threading.Lock()
        self.gripper: schemas.GripperState | None = None
        self.closing_seen = 0
        self.let_go_seen = 0  # gripper states that report a release under way
        self.decisions: list[schemas.ReleaseDecision] = []
        self.writer: RecordingWriter | None = None
        self.command_seq = 0
        self.commands = session.declare_publisher(keys.topic_key(robot, "gripper/command"))
        self._subscriber = session.declare_subscriber(f"{self.prefix}/**", self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key, payload = str(sample.key_expr), sample.payload.to_bytes()
        with self.lock:
            if self.writer is not None:
                self.writer.write(key, payload, time.time_ns(), str(sample.encoding))
        schema = keys.schema_for_key(key)
        if schema not in (schemas.GripperState, schemas.ReleaseDecision):
            return
        try:
            message = schemas.decode(payload, schema)
        except schemas.SchemaError:
            return
        with self.lock:
            if isinstance(message, schemas.GripperState):
                self.gripper = message
                self.closing_seen += message.grasp == "closing"
                self.let_go_seen += message.grasp == "releasing"
            else:
                self.decisions.append(message)

    def query(self, selector: str, timeout: float = 10.0) -> dict[str, Any]:
        for reply in self.session.get(selector, timeout=timeout):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes())
        raise RuntimeError(f"no answer on {selector}")

    def status(self, service: str) -> dict[str, Any] | None:
        try:
            return self.query(keys.status_key(self.robot, service), timeout=2.0)
        except RuntimeError:
            return None

    def grasp(self, grasp: str, timeout_s: float = 8.0) -> None:
        """Have the gripper grasp the object the world placed in the hand.

        Every trial: the grasp reports ``closing`` first, so fusion sees one handover end
        and the next begin after the reset (whose jolt to the arm then lies before it).
        """
        command = schemas.GripperCommand(
            stamp_ns=time.time_ns(),
            seq=self.command_seq,
            robot=self.robot,
            command=f"grasp_{grasp}",
            decision_seq=-1,
            issuer="experiment",
        )
        self.command_seq += 1
        closing_before = self.closing_seen
        self.commands.put(schemas.encode(command))
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            state = self.gripper
            closed = self.closing_seen > closing_before
            if closed and state is not None and state.grasp == grasp and state.holding:
                return
            time.sleep(0.02)
        raise RuntimeError(f"the gripper did not grasp ({state.grasp if state else 'no state'})")

    def set_up(self, grasp: str, what: str, attempts: int = 3, retry_s: float = 0.0) -> int:
        """The world reset with the bottle in the hand, the gripper's ``grasp`` closed on it
        and fusion holding. A set-up that fails (a grasp that does not settle) is done
        again, after a pause, until ``attempts`` have failed and ``retry_s`` has passed;
        returns how many it took. ``what``: the trial, for the log."""
        attempt, deadline = 0, time.monotonic() + retry_s
        while True:
            try:
                reset = self.query(f"{self.prefix}/sim/reset?grasp={grasp}")
                if not reset.get("ok"):
                    raise RuntimeError(f"the world did not reset: {reset}")
                self.grasp(grasp)
                self.wait_for_holding()
                return attempt + 1
            except RuntimeError as error:
                attempt += 1
                if attempt >= attempts and time.monotonic() >= deadline:
                    raise
                log.warning("setting up %s again: %s", what, error)
                time.sleep(1.0)

    def wait_for_let_go(self, seen_before: int, timeout_s: float = LET_GO_WAIT_S) -> bool:
        """Wait until the gripper reports a release begun since ``let_go_seen`` was
        ``seen_before``; False if it did not within ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.lock:
                if self.let_go_seen > seen_before:
                    return True
            time.sleep(0.02)
        return False

    def wait_for_holding(self, timeout_s: float = 5.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            status = self.status("fusion") or {}
            if (status.get("state") or {}).get(self.robot) == "holding":
                return
            time.sleep(0.05)
        raise RuntimeError("fusion did not reach the holding state")

    def close(self) -> None:
        self._subscriber.undeclare()
        self.commands.undeclare()
        with self.lock:
            writer, self.writer = self.writer, None
        if writer is not None:  # a trial cut short: its recording still ends as a valid file
            writer.close()


def wait_for_pipeline(
    lab: Lab, timeout_s: float = 60.0, services: tuple[str, ...] = PIPELINE
) -> None:
    deadline = time.monotonic() + timeout_s
    missing: list[str] = list(services)
    while time.monotonic() < deadline:
        missing = [name for name in services if lab.status(name) is None]
        if not missing and lab.gripper is not None:
            return
        time.sleep(0.5)
    raise RuntimeError(f"not up after {timeout_s:.0f} s: {', '.join(missing) or 'gripper state'}")
