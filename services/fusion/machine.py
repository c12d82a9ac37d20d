"""The release state machine: pure logic, no I/O, driven by stamped inputs.

States: ``idle`` (the hand holds nothing it grasped) → ``holding`` (the gripper reports a
power or pinch grasp that holds the object; a handover begins) → ``acting`` (the receiver
acts: an action estimate, a force above threshold, a grasp seen) → a decision: ``release``
→ ``released`` (until the gripper lets go: ``idle``), or keep → back to ``holding`` (an
early keep stays ``acting`` until the full window's estimate). An early hold estimate is
not acted on unless ``early_holds`` is set: a grasp that carries nothing lets go within a
second, so a hold is weighed on its full window. At most one release per handover.

Time is the robot's clock: ``now`` is the newest joint-state stamp, and every piece of
evidence must be at most ``max_age_ms`` older than it. Evidence stamped ahead of it by more
than the slop but no more than ``max_age_ms`` waits for the joint states queued behind it
(clocks.py's ``ClockWait``; the wait counts toward its age); further ahead is a clock
fault. Inputs whose stamps come from elsewhere (the gripper's host) and the clock itself
are judged by when they arrived (``arrival_ns``, the caller's monotonic clock): a gripper
or arm that went quiet blocks a release. Fingertip frames come from the camera host's
clock: while their stamps lie more than ``max_skew_ms`` off the robot's clock at their
arrival (median of recent frames), none is paired. A release also needs every service the
policy depends on to be alive (liveliness), and the arm to be still: not moving, by its
joint velocities, nor settling after a move (common/motion.py; the reason says which joint
moves how fast). Anything stale, missing, malformed or contradictory means keep holding,
and the decision says why.

What a policy triggers on and pairs with is its row in :mod:`services.fusion.policies`;
each modality's evidence is weighed by its function in :mod:`services.fusion.evidence`.
The body below only sequences inputs and combines evidence records.
"""

from dataclasses import replace
from enum import IntEnum, StrEnum
from typing import Any

from common import schemas
from common.motion import ArmMotion
from common.sync import ApproximateTimeSynchronizer, Synced
from common.vocabulary import HOLDING_GRASPS
from services.fusion.after_bump import HoldAfterBump
from services.fusion.clocks import CameraSkew, ClockWait, DeliveryFloor
from services.fusion.config import FusionConfig
from services.fusion.evidence import (
    ROBOT_CLOCK_TRIGGERS,
    Decision,
    Evidence,
    FrameSeen,
    Trigger,
    TriggerKind,
    Weighing,
    frame_problem,
    ms,
    read_as_hold_after,
    read_by_force,
)
from services.fusion.force import ForceMonitor
from services.fusion.policies import MODALITIES, POLICY_TABLE, required_services

__all__ = ["FusionConfig", "FusionState", "ReleaseMachine", "required_services"]


class FusionState(StrEnum):
    IDLE = "idle"  # the hand holds nothing it grasped
    HOLDING = "holding"  # a handover is under way
    ACTING = "acting"  # the receiver acts: a decision is pending
    RELEASED = "released"  # released, until the gripper lets go


# The states in which the robot holds the object out and evidence is weighed.
ENGAGED = frozenset({FusionState.HOLDING, FusionState.ACTING})


class Stream(IntEnum):
    """The synchroniser's streams: a trigger, paired with a fingertips frame."""

    TRIGGER = 0
    FRAME = 1


class ReleaseMachine:
    def __init__(self, config: FusionConfig, force: ForceMonitor | None = None) -> None:
        self.row = POLICY_TABLE[config.policy]
        if self.row.uses("force") and force is None:
            raise ValueError(f"policy {config.policy} needs a ForceMonitor")
        self.config = config
        self.force = force
        # Action-triggered policies only: the force policies trigger on the force itself,
        # and the vision policy is the thesis's baseline, which a push fools by design.
        self.push_guard = (
            config.push_guard()
            if self.row.trigger == "action" and config.push_guard_n > 0
            else None
        )
        self.after_bump = (
            HoldAfterBump(config.hold_after_bump_ms)
            if self.push_guard is not None and config.hold_after_bump_ms > 0
            else None
        )
        self.needs = self.row.needs
        self.state = FusionState.IDLE
        self.handover = 0
        self.handover_start_ns: int | None = None
        self.now_ns: int | None = None
        self.clock_arrival_ns: int | None = None
        self.gripper_state: schemas.GripperState | None = None
        self.gripper_arrival_ns: int | None = None
        self.alive: set[str] = set()
        self.sync: ApproximateTimeSynchronizer[Any] = ApproximateTimeSynchronizer(
            len(Stream), config.queue_size, round(config.slop_ms * 1e6)
        )
        self.acting_onset_ns: int | None = None
        self.decided_onsets: set[int] = set()
        self.vision_run: list[FrameSeen] = []
        self.vision_fired = False
        self.last_frame: FrameSeen | None = None
        self.released_at_ns: int | None = None
        self.last_decision_ns: int | None = None
        self.malformed_noted: set[str] = set()
        self.counts: dict[str, int] = {
            "release": 0,
            "keep": 0,
            "unexecuted_release": 0,
            "skewed_frames": 0,
            "early_holds_waited": 0,
        }
        self.camera_skew = CameraSkew(config.skew_frames, config.max_skew_ms)
        self.motion = ArmMotion(config.motion_rule())
        self.delivery = DeliveryFloor(config.clock_drift, round(config.stall_gap_ms * 1e6))
        self.clock_wait: ClockWait[tuple[Trigger, FrameSeen | None]] = ClockWait(
            round(config.slop_ms * 1e6), round(config.max_age_ms * 1e6)
        )

    # ---- inputs ------------------------------------------------------------------------
    def liveliness(self, service: str, alive: bool) -> None:
        (self.alive.add if alive else self.alive.discard)(service)

    def gripper(self, state: schemas.GripperState, arrival_ns: int) -> list[Decision]:
        self.gripper_state, self.gripper_arrival_ns = state, arrival_ns
        grasping = state.holding and state.grasp in HOLDING_GRASPS
        if self.force is not None and state.grasp in HOLDING_GRASPS:
            self.force.set_grasp(state.grasp)
        if self.push_guard is not None and state.grasp in HOLDING_GRASPS:
            self.push_guard.set_grasp(state.grasp)
        if self.state == FusionState.RELEASED and not grasping:
            self.state = FusionState.IDLE  # the hand let go: this handover is over
        elif self.state == FusionState.IDLE and grasping:
            self._begin_handover()
        elif self.state in ENGAGED and not grasping:
            self.state = FusionState.IDLE  # gone without our release (an operator, a drop)
        return []

    def joint_state(self, state: schemas.JointState, arrival_ns: int) -> list[Decision]:
        if self.now_ns is None or state.stamp_ns > self.now_ns:
            self.now_ns = state.stamp_ns
        self.clock_arrival_ns = arrival_ns
        self.delivery.note(state.stamp_ns, arrival_ns)
        self.motion.push(state.stamp_ns, state.velocity)
        decisions: list[Decision] = []
        if self.force is not None and self.state in ENGAGED:
            fired = self.force.push(state.stamp_ns, state.position, state.effort)
            if fired is not None:
                trigger = Trigger(TriggerKind.FORCE, fired.stamp_ns, fired.onset_ns, force=fired)
                decisions += self.triggered(trigger, arrival_ns)
        if self.push_guard is not None and self.state in ENGAGED:
            self.push_guard.push(state.stamp_ns, state.position, state.effort)
            if self.after_bump is not None:
                holding = self.state == FusionState.HOLDING
                found = self.after_bump.push(state.stamp_ns, self.push_guard, holding)
                if found is not None:
                    decisions += self._hold_after_bump(*found, state.stamp_ns, arrival_ns)
        for (trigger, frame), waited in self.clock_wait.due(self.now_ns, arrival_ns):
            decisions.append(self._decide(trigger, frame, arrival_ns, waited_ns=waited))
        decisions += self._expire(arrival_ns)
        return decisions

    def wrench(self, wrench: schemas.Wrench, arrival_ns: int) -> list[Decision]:
        """A wrist sensor's wrench: the push guard's force, where it reads one."""
        if self.push_guard is not None and self.state in ENGAGED:
            self.push_guard.push_wrench(wrench.stamp_ns, wrench.force)
        return []

    def action(self, action: schemas.ActionEstimate, arrival_ns: int) -> list[Decision]:
        if not self.row.uses("action"):
            return []
        if not action.complete and not self.config.early:
            return []
        if not action.complete and action.label == "hold" and not self.config.early_holds:
            self.counts["early_holds_waited"] += 1  # its full window decides
            return []
        if action.onset_ns in self.decided_onsets:
            return []  # this act has had its final decision
        trigger = Trigger(TriggerKind.ACTION, action.stamp_ns, action.onset_ns, action=action)
        if self.state not in ENGAGED:
            return [self._keep(trigger, arrival_ns, f"the robot is {self._state_words()}")]
        if self.handover_start_ns is not None and action.onset_ns < self.handover_start_ns:
            return [self._keep(trigger, arrival_ns, "its onset lies before this handover began")]
        self.state, self.acting_onset_ns = FusionState.ACTING, action.onset_ns
        return self.triggered(trigger, arrival_ns)

    def fingertips(
        self, detections: schemas.FingertipDetections, arrival_ns: int
    ) -> list[Decision]:
        if not self.row.uses("fingertips"):
            return []
        frame = self.last_frame = FrameSeen.of(detections)
        if self.now_ns is not None and self.clock_arrival_ns is not None:
            robot_time = self.now_ns + (arrival_ns - self.clock_arrival_ns)
            self.camera_skew.note(frame.stamp_ns, robot_time)
        if self.camera_skew.problem() is not None:
            self.counts["skewed_frames"] += 1
            self.vision_run, self.vision_fired = [], False
            return []  # never paired: on another clock, "within the slop" means nothing
        if self.row.trigger == "fingertips":
            return self._vision_frame(frame, arrival_ns)
        return self._synced(self.sync.push(Stream.FRAME, frame.stamp_ns, frame), arrival_ns)

    def camera_skew_ms(self) -> float | None:
        return self.camera_skew.skew_ms()

    def malformed(self, stream: str, reason: str, arrival_ns: int) -> list[Decision]:
        """An input that was refused; while acting on the object, say why nothing happens."""
        if self.state not in ENGAGED or stream in self.malformed_noted:
            return []
        self.malformed_noted.add(stream)
        now = self.now_ns or 0
        trigger = Trigger(TriggerKind.INPUT, now, self.acting_onset_ns or now)
        return [self._keep(trigger, arrival_ns, f"a malformed {stream} was refused: {reason}")]

    # ---- logic ---------------------------------------------------------------------------
    def _begin_handover(self) -> None:
        self.state = FusionState.HOLDING
        self.handover += 1
        self.handover_start_ns = self.now_ns
        self.acting_onset_ns = None
        self.decided_onsets.clear()
        self.vision_run, self.vision_fired = [], False
        self.malformed_noted.clear()
        self.clock_wait.clear()
        self.released_at_ns = None
        for stream in Stream:
            for stamp, _ in self.sync.pending(stream):
                self.sync.discard(stream, stamp)
        if self.force is not None:
            self.force.reset()
        if self.push_guard is not None:
            self.push_guard.reset()
        if self.after_bump is not None:
            self.after_bump.reset()

    def _hold_after_bump(
        self, window: schemas.ActionEstimate, bearing: str, now_ns: int, arrival_ns: int
    ) -> list[Decision]:
        """A kept bump's window read again as the hold that followed it (after_bump.py)."""
        trigger = Trigger(
            TriggerKind.ACTION, now_ns, window.onset_ns, action=window, held_after=bearing
        )
        self.state, self.acting_onset_ns = FusionState.ACTING, window.onset_ns
        return self.triggered(trigger, arrival_ns)

    def _state_words(self) -> str:
        return {
            FusionState.IDLE: "not holding the object",
            FusionState.RELEASED: "releasing it already (one release per handover)",
        }.get(self.state, str(self.state))

    def _vision_frame(self, frame: FrameSeen, arrival_ns: int) -> list[Decision]:
        if self.state not in ENGAGED:
            self.vision_run = []
            return []
        problem = frame_problem(frame)
        if problem is not None or not frame.grasped:
            self.vision_run, self.vision_fired = [], False
            if problem is not None:
                return self.malformed("fingertips", problem, arrival_ns)
            return []
        if self.vision_run and self.vision_run[-1].stamp_ns == frame.stamp_ns:
            self.vision_run[-1] = frame  # one frame seen again counts once
        else:
            self.vision_run.append(frame)
        if self.vision_fired or len(self.vision_run) < self.config.vision_frames:
            return []
        self.vision_fired = True
        run = self.vision_run[-self.config.vision_frames :]
        trigger = Trigger(
            TriggerKind.VISION, frame.stamp_ns, self.vision_run[0].stamp_ns, frames=run
        )
        self.state = FusionState.ACTING
        return [self._decide(trigger, None, arrival_ns)]

    def triggered(self, trigger: Trigger, arrival_ns: int) -> list[Decision]:
        """A trigger from the policy's triggering modality: decide, or wait for its pair."""
        if self.row.pairs_with is None:
            return self._decide_on_clock(trigger, None, arrival_ns)
        return self._synced(self.sync.push(Stream.TRIGGER, trigger.stamp_ns, trigger), arrival_ns)

    def _synced(self, synced: Synced[Any] | None, arrival_ns: int) -> list[Decision]:
        if synced is None:
            return []
        trigger, frame = synced.items
        return self._decide_on_clock(trigger, frame, arrival_ns)

    def _decide_on_clock(
        self, trigger: Trigger, frame: FrameSeen | None, arrival_ns: int
    ) -> list[Decision]:
        """Decide now, or once the robot's clock has caught up with evidence stamped ahead
        of it by fusion's own queue of joint states (clocks.py's ClockWait)."""
        newest = max(trigger.stamp_ns, frame.stamp_ns if frame is not None else 0)
        if self.clock_wait.waits(self.now_ns, newest):
            self.clock_wait.add(newest, arrival_ns, (trigger, frame))
            return []
        return [self._decide(trigger, frame, arrival_ns)]

    def _expire(self, arrival_ns: int) -> list[Decision]:
        """Triggers whose frame did not come in time; a release the gripper never did."""
        decisions: list[Decision] = []
        now = self.now_ns
        if now is None:
            return decisions
        config = self.config  # at every joint state: the bounds in ns, without rounding
        for stamp, trigger in self.sync.pending(Stream.TRIGGER):
            if now - stamp <= config.pair_wait_ms * 1e6:
                continue
            self.sync.discard(Stream.TRIGGER, stamp)
            decisions.append(self._decide(trigger, None, arrival_ns, unpaired=True))
        if (
            self.state == FusionState.ACTING
            and self.acting_onset_ns is not None
            and now - self.acting_onset_ns > config.acting_timeout_ms * 1e6
        ):
            self.state = FusionState.HOLDING  # the act's stream broke off (a gap, a restart)
        if (
            self.state == FusionState.RELEASED
            and self.released_at_ns is not None
            and now - self.released_at_ns > config.release_timeout_ms * 1e6
        ):
            self.counts["unexecuted_release"] += 1
            self.state = FusionState.HOLDING
            self.released_at_ns = None
        return decisions

    def _keep(self, trigger: Trigger, arrival_ns: int, why: str) -> Decision:
        return self._decide(trigger, None, arrival_ns, forced_keep=why)

    def _decide(
        self,
        trigger: Trigger,
        frame: FrameSeen | None,
        arrival_ns: int,
        *,
        unpaired: bool = False,
        forced_keep: str | None = None,
        waited_ns: int = 0,
    ) -> Decision:
        config = self.config
        now = self._robot_time(trigger)
        weighing = Weighing(trigger, frame, unpaired, self.last_frame, config)
        records: list[Evidence] = [
            record
            for name in self.row.weighs
            if (record := MODALITIES[name].weigh(weighing)) is not None
        ]
        if self.push_guard is not None and (
            config.hold_by_force or config.pull_by_force_n or trigger.held_after
        ):
            records = [self._read_by_force(record, trigger, now) for record in records]
        problems: list[str] = [] if forced_keep is None else [forced_keep]
        findings = [record.finding for record in records if record.finding]
        verdicts = [record.verdict for record in records if record.verdict is not None]
        evidence: dict[str, int] = {}
        fields: dict[str, Any] = {}
        for record in records:
            problems += record.problems
            evidence |= record.stamps()
            fields |= record.fields
        if waited_ns:
            findings.append(f"waited {ms(waited_ns):g} ms for the robot's clock")
        problems += self._input_problems(now, arrival_ns, evidence, waited_ns)
        skew = self.camera_skew.problem() if self.row.uses("fingertips") else None
        if skew is not None:
            problems.append(skew)
        if self.state not in ENGAGED and forced_keep is None:
            problems.append(f"the robot is {self._state_words()}")
        verdict = bool(verdicts) and all(verdicts)
        if verdict and self.push_guard is not None and trigger.kind == TriggerKind.ACTION:
            label = trigger.action.label if trigger.action is not None else None
            pushed, bearing = self.push_guard.verdict(now, label, trigger.onset_ns)
            problems += [pushed] if pushed is not None else []
            findings += [bearing] if bearing is not None else []
        release = verdict and not problems
        ages = {stream: ms(now - stamp + waited_ns) for stream, stamp in evidence.items()}
        evidence["joint_states"] = now
        if self.gripper_state is not None:
            evidence["gripper/state"] = self.gripper_state.stamp_ns
        head = "release" if release else "keep"
        text = "; ".join(findings) if findings else "no evidence"
        if problems:
            text += "; " + "; ".join(problems)
        elif release:
            alive = ", ".join(sorted(self.needs))
            text += f"; inputs fresh (≤ {config.max_age_ms:g} ms), {alive} alive"
        decision = Decision(
            release=release,
            reason=f"{head}: {text}",
            trigger=trigger.kind,
            onset_ns=max(0, trigger.onset_ns),
            stamp_ns=self._decision_stamp(now),
            latency_ms=(now - trigger.onset_ns) / 1e6,
            action=fields.get("action"),
            grasped=fields.get("grasped"),
            evidence_stamps=evidence,
            ages_ms=ages,
            force_n=list(trigger.force.force_n) if trigger.force else None,
            handover=self.handover,
        )
        self._after(decision, trigger)
        decision.state = self.state
        return decision

    def _read_by_force(self, record: Evidence, trigger: Trigger, now: int) -> Evidence:
        """A full no-action window taken for the receiving act its force shows, if any: a
        hold (``hold_by_force``; not where a push was held near its onset), else a pull
        (``pull_by_force_n``)."""
        action, guard = trigger.action, self.push_guard
        if record.stream != "action" or action is None or guard is None:
            return record
        if trigger.held_after is not None:
            return read_as_hold_after(record, action, trigger.held_after, now)
        if action.label != "no-action" or not action.complete or record.problems:
            return record
        if self.config.hold_by_force and (held := guard.held(now, trigger.onset_ns)):
            # A held push's drift can be cut as a new window and read as no-action, its
            # force since that onset small and level: sealed round 25's false release.
            if (pushed := guard.pushed_near(trigger.onset_ns)) is None:
                return read_by_force(record, action, "hold", held)
            record = replace(
                record,
                finding=f"{record.finding}; not read as a hold by the force: the receiver "
                f"pushed until {pushed} its onset",
            )
        pulled = guard.pulled(now, trigger.onset_ns, self.config.pull_by_force_n)
        return record if pulled is None else read_by_force(record, action, *pulled)

    def _decision_stamp(self, now: int) -> int:
        """``now``, or 1 ns after the last decision's stamp where that is not before it.

        Two decisions can fall on one joint state (a bump's full window and a pull's early
        estimate), or a trigger stamped a little ahead can set one ahead of the next. The
        decisions' stamps go on rising, so that a subscriber that takes one message per
        stamp (a time synchroniser, a log keyed by stamp) sees both: the gripper did so
        once, and dropped a release with its command (the soak in the world, 2026-12-25).
        A stamp further back than the slop is a robot clock that restarted, and is kept."""
        last = self.last_decision_ns
        ahead = round(self.config.slop_ms * 1e6)  # further back than that: a new robot clock
        stamp = last + 1 if last is not None and 0 <= last - now <= ahead else now
        self.last_decision_ns = stamp
        return stamp

    def _robot_time(self, trigger: Trigger) -> int:
        """The robot's clock at a decision: the newest joint state, or the trigger's stamp.

        An action's window ends on a joint state's stamp, and a force trigger is one: when
        that joint state itself is still on its way (they travel on different keys), its
        stamp is already the robot's time. Not beyond the slop: a trigger stamped far ahead
        is a clock fault, which the age checks must see.
        """
        now = self.now_ns
        if trigger.kind not in ROBOT_CLOCK_TRIGGERS:
            return now if now is not None else trigger.stamp_ns
        if now is None:
            return trigger.stamp_ns
        ahead = trigger.stamp_ns - now
        return trigger.stamp_ns if 0 < ahead <= round(self.config.slop_ms * 1e6) else now

    def _input_problems(
        self, now: int, arrival_ns: int, evidence: dict[str, int], waited_ns: int = 0
    ) -> list[str]:
        config = self.config
        problems = []
        timeout_ns = round(config.input_timeout_ms * 1e6)
        if self.now_ns is None or self.clock_arrival_ns is None:
            problems.append("missing: no joint states (the robot's clock is unknown)")
        elif arrival_ns - self.clock_arrival_ns > timeout_ns:
            problems.append(
                f"stale: no joint state for {ms(arrival_ns - self.clock_arrival_ns):g} ms"
            )
        elif (late := self.delivery.lateness_ns(self.now_ns, arrival_ns)) > round(
            config.max_age_ms * 1e6
        ):
            problems.append(
                f"late: the robot's clock is {ms(late):g} ms behind its usual delivery "
                "(a stalled link catching up)"
            )
        if self.gripper_state is None or self.gripper_arrival_ns is None:
            problems.append("missing: no gripper state")
        elif arrival_ns - self.gripper_arrival_ns > timeout_ns:
            problems.append(
                f"stale: no gripper state for {ms(arrival_ns - self.gripper_arrival_ns):g} ms"
            )
        max_age_ns = round(config.max_age_ms * 1e6)
        slop_ns = round(config.slop_ms * 1e6)
        for stream, stamp in evidence.items():
            age = now - stamp  # and the time it waited for the clock, which it aged by too
            if age + waited_ns > max_age_ns:
                problems.append(
                    f"stale: {stream} is {ms(age + waited_ns):g} ms old (max {config.max_age_ms:g})"
                )
            elif age < -slop_ns:
                problems.append(
                    f"clock: {stream} is stamped {ms(-age):g} ms ahead of the robot's clock"
                )
        moving = self.motion.problem(now) if self.now_ns is not None else None
        if moving is not None:
            problems.append(moving)
        dead = sorted(self.needs - self.alive)
        if dead:
            problems.append(f"not alive: {', '.join(dead)}")
        return problems

    def _after(self, decision: Decision, trigger: Trigger) -> None:
        self.counts["release" if decision.release else "keep"] += 1
        if decision.release:
            self.state = FusionState.RELEASED
            self.released_at_ns = decision.stamp_ns
            return
        if self.state != FusionState.ACTING:
            return
        final = trigger.action is None or trigger.action.complete or not self.config.early
        if trigger.action is not None and final:
            self.decided_onsets.add(trigger.action.onset_ns)
            if self.after_bump is not None and trigger.held_after is None:
                self.after_bump.kept(trigger.action)
        if final and trigger.kind != TriggerKind.INPUT:
            self.state = FusionState.HOLDING
