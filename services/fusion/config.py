"""Fusion's settings: one frozen dataclass that checks itself (pure).

Each field's ``help`` metadata is its flag's help text: ``handover fusion`` builds its
command line from these fields (:mod:`common.flags`), so a new setting is one field here.
"""

from dataclasses import dataclass, field

from common.flags import setting
from common.motion import INSTANT_RAD_S, SETTLE_S, SPAN_S, THRESHOLD_RAD_S, MotionRule
from common.vocabulary import POLICIES, Policy
from services.fusion.force import ForceConfig
from services.fusion.push_guard import SOURCES, PushGuard


@dataclass(frozen=True)
class FusionConfig:
    policy: Policy = setting(Policy.FUSION, "the release policy", flag=False)
    max_age_ms: float = setting(300.0, "evidence age at the decision, on the robot's clock (ms)")
    slop_ms: float = setting(50.0, "trigger ↔ fingertips frame pairing tolerance (ms)")
    queue_size: int = setting(64, "messages kept per synchronised stream")
    pair_wait_ms: float = setting(300.0, "how long a trigger waits for its frame (robot ms)")
    input_timeout_ms: float = setting(
        500.0, "gripper state and joint states older than this by arrival are stale (ms)"
    )
    vision_frames: int = setting(3, "vision policy: consecutive grasped frames")
    early: bool = setting(True, "act on early action estimates (else full windows only)")
    # A grasp that carries nothing lets go within a second, a hold stays (LAB.md §5): of the
    # sealed rounds' grasps let go that were released once a hold had to be borne out by
    # its force, 9 of 10 were released on an early hold estimate, while the touch was still on.
    early_holds: bool = setting(
        False, "act on early hold estimates (else a hold is released on its full window)"
    )
    release_timeout_ms: float = setting(3000.0, "a release the gripper never carried out (ms)")
    acting_timeout_ms: float = setting(1500.0, "an early keep whose full window never came (ms)")
    max_skew_ms: float = setting(
        500.0, "camera clock vs the robot's, median over recent frames (ms)"
    )
    # A simulated world slows down with the CPU it gets, so by default (1.0) the robot's
    # clock may fall behind ours at any rate while its samples keep coming. A real arm's
    # stamps keep real time (compose.hardware.yaml sets 0.05): there a delivery that keeps
    # growing is a backlog on the link.
    clock_drift: float = setting(
        1.0, "how fast the robot's clock may fall behind ours without counting as late (0…1)"
    )
    stall_gap_ms: float = setting(
        100.0, "an arrival gap longer than this is a stall: the delivery floor stops rising (ms)"
    )
    skew_frames: int = setting(9, "frames in the camera skew's median")
    motion_threshold_rad_s: float = setting(
        THRESHOLD_RAD_S,
        "the arm moves while a joint's mean velocity over motion_span_ms exceeds this; no "
        "release then (rad/s; common/motion.py)",
    )
    motion_instant_rad_s: float = setting(
        INSTANT_RAD_S, "…or while one joint state's velocity exceeds this (rad/s)"
    )
    motion_span_ms: float = setting(SPAN_S * 1e3, "the span of the mean velocity (ms)")
    motion_settle_ms: float = setting(
        SETTLE_S * 1e3, "no release this long after the arm stops moving (ms)"
    )
    push_guard_n: float = setting(
        3.0,
        "no release on an action estimate while the force at the object goes back or down by "
        "more than this (N; services/fusion/push_guard.py); 0 turns the guard off",
    )
    # Both apply only once the arm's torques have changed in a handover: a client that plays
    # the arm with constant torques (PROTOCOL.md asks no more) bears nothing out.
    push_guard_pull_n: float = setting(
        1.0,
        "…and on a pull or pull-up estimate while the force since its onset pulls by less "
        "than this (N; 0: off)",
    )
    push_guard_hold_n: float = setting(
        0.45, "…and on a hold estimate while the force since its onset is under this (N; 0: off)"
    )
    # Sealed round 15 released a bump then push whose let-go read as a pull, borne out by
    # 1.01 N; the development population's still let-gos reached 1.1 N (services/fusion/
    # push_guard.py).
    push_guard_pull_after_push_n: float = setting(
        2.0,
        "…and by this (N) where the receiver pushed (for 200 ms or more) within 500 ms "
        "before the estimate's onset (0 or under push_guard_pull_n: off)",
    )
    # A hold supports the object (LAB.md §5): up, with some sideways. Sealed round 11 released
    # a push whose window read as a hold, borne out by 1.25 N that went back by 1.24 N; a
    # development run, a push's window read as no-action and taken for a hold, 1.8 N down.
    push_guard_hold_back_n: float = setting(
        1.0,
        "…and on a hold estimate whose force since its onset goes back toward the robot by "
        "more than this within 30° of level (LAB.md §5's push) (N; 0: off)",
    )
    # A development run on 4206940's decisions released a grasp let go whose no-action window
    # was taken for a hold by its force: 0.46 N, 0.40 N of it down. The development holds
    # went down by 0.03 N at most.
    push_guard_hold_down_n: float = setting(
        0.3,
        "…and on a hold estimate whose force since its onset goes down by more than this "
        "(N; 0: off; a hold supports the object, LAB.md §5)",
    )
    # After a bump, a gentle hold's onset comes late and its baseline has taken the hold in;
    # 5 of sealed rounds 16–20's 11 missed holds after a bump (services/fusion/push_guard.py).
    push_guard_hold_lookback_ms: float = setting(
        500.0,
        "…and a hold under push_guard_hold_n, its onset within 3 s after a force of "
        "push_guard_n or more, is weighed again against the baseline this long before its "
        "onset (ms; 0: off)",
    )
    # LAB.md §5's gentlest holds read as no-action to the network (services/fusion/evidence.py).
    hold_by_force: bool = setting(
        True,
        "take a full window read as no-action for a hold where the force at the object since "
        "its onset passes every hold check of the push guard and no push was held from 500 ms "
        "before its onset on",
    )
    # A pull that begins while a bump rings, or just after it, can read as no-action: 4 of
    # the 20 receiving acts missed offline in the development population and sealed rounds
    # 15–19's plans, each pulling by 7.3–16.1 N since its onset. No keep run's no-action
    # window pulled by more than 0.37 N (docs/fusion.md).
    pull_by_force_n: float = setting(
        3.0,
        "take a full window read as no-action, and not for a hold, for a pull where the force "
        "at the object since its onset pulls by this much (N) or more, within 60° of toward "
        "the receiver and no more than 30° below level, and passes every pull check of the "
        "push guard (0: off)",
    )
    # A hold begun inside a bump's window gets no window of its own where outlast.py does not
    # find it: 6 of the 16 receiving acts still missed offline (services/fusion/after_bump.py).
    hold_after_bump_ms: float = setting(
        500.0,
        "take a full window read as a bump (or no-action) for a hold where, after the bump "
        "rang out, the force at the object since that window's onset passes every hold check "
        "of the push guard for this long (ms; 0: off)",
    )
    push_guard_span_ms: float = setting(100.0, "the push guard averages the force this long (ms)")
    # §5's tremor (8–12 Hz, up to 1 N) is bigger than a touch's gap to a hold: two to three
    # of its periods average it out (services/fusion/push_guard.py).
    push_guard_hold_span_ms: float = setting(
        250.0, "…and a hold's force this long, once this much of the hold is in (ms)"
    )
    push_guard_source: str = setting(
        "torques",
        "where the push guard reads the force at the object: torques (the joint torques, "
        "LAB.md §1) or wrench (handover/{robot}/wrench, a wrist F/T sensor's Wrench/1)",
    )
    force: ForceConfig = field(default_factory=ForceConfig)

    def __post_init__(self) -> None:
        if self.policy not in POLICIES:
            raise ValueError(f"policy {self.policy!r} must be one of {', '.join(POLICIES)}")
        object.__setattr__(self, "policy", Policy(self.policy))
        if self.vision_frames < 1 or self.queue_size < 1 or self.skew_frames < 1:
            raise ValueError("vision_frames, queue_size and skew_frames must be at least 1")
        self.motion_rule()  # checks the motion settings
        margins = (
            self.pull_by_force_n,
            self.hold_after_bump_ms,
            self.push_guard_pull_n,
            self.push_guard_hold_n,
            self.push_guard_hold_back_n,
            self.push_guard_pull_after_push_n,
            self.push_guard_hold_down_n,
            self.push_guard_hold_lookback_ms,
        )
        if min(margins) < 0:
            raise ValueError(
                "pull_by_force_n, hold_after_bump_ms, push_guard_pull_n, push_guard_hold_n, "
                "push_guard_hold_back_n, push_guard_pull_after_push_n, push_guard_hold_down_n "
                "and push_guard_hold_lookback_ms must be ≥ 0"
            )
        if self.push_guard_n < 0 or self.push_guard_span_ms <= 0:
            raise ValueError("push_guard_n must be at least 0 and push_guard_span_ms positive")
        if self.push_guard_hold_span_ms <= 0:
            raise ValueError("push_guard_hold_span_ms must be positive")
        if self.push_guard_source not in SOURCES:
            raise ValueError(f"push_guard_source must be one of {', '.join(SOURCES)}")
        if not 0 <= self.clock_drift <= 1 or self.stall_gap_ms < 0:
            raise ValueError("clock_drift must lie in [0, 1] and stall_gap_ms be at least 0")

    def motion_rule(self) -> MotionRule:
        return MotionRule(
            self.motion_threshold_rad_s,
            self.motion_span_ms / 1e3,
            self.motion_settle_ms / 1e3,
            self.motion_instant_rad_s,
        )

    def push_guard(self) -> PushGuard:
        """The push guard these settings describe (the Gen3's kinematics)."""
        return PushGuard.for_gen3(
            self.push_guard_n,
            self.push_guard_span_ms,
            self.force,
            self.push_guard_pull_n,
            self.push_guard_hold_n,
            self.push_guard_hold_span_ms,
            self.push_guard_source,
            self.push_guard_hold_back_n,
            self.push_guard_pull_after_push_n,
            self.push_guard_hold_down_n,
            self.push_guard_hold_lookback_ms,
        )
