"""``handover world``: the simulated lab as a real-time service.

The physics advances in 1 ms steps paced to the wall clock. The world speaks to the
bridges through its hardware faces (:mod:`sim.hardware`): arm feedback as Kortex reports
it, raw colour and depth frames, the SDH's line protocol. Stamps are the simulated
acquisition times on the wall clock's scale. Ground truth goes out on
``handover/{robot}/sim/truth``.

Trial control (queryables, JSON replies):

- ``handover/{robot}/sim/reset?grasp=power|pinch``: arm to the handover pose, the bottle
  in the hand as that grasp holds it (power by default), the receiver away; the arm's
  feedback pauses while the grasp settles (0.6 s), and the clock re-anchors to the wall
  clock (time lost to a stalled CPU does not carry over to the next trial);
- ``handover/{robot}/sim/trial?subject=s07;action=pull;index=0``: the subject performs the
  action now (Zenoh separates parameters with ``;``; ``&`` works too); with
  ``scenario=push-pull`` instead of ``action``, one of sim/scenarios.py's adversarial
  handovers (the reply adds ``scenario``, ``expect`` and ``receiving_onset_ns``);
- ``handover/{robot}/sim/result``: the current trial's phase, where the object is, onset,
  release, the receiver's peak force and pull impulse before the release, and the world's
  clock now (``now_ns``: the stamps' clock, behind the wall clock when the CPU is short).
"""

import dataclasses
import json
import threading
import time
from typing import Any

import msgpack
import numpy as np
import zenoh

from common import keys
from common.service import Service, query_parameters
from common.vocabulary import HOLDING_GRASPS
from sim import hardware
from sim.lab import Lab
from sim.looks import apply_appearance, trial_variation
from sim.receiver import ACTIONS, Trial, plan_trial, subject
from sim.scenarios import Scenario, plan_scenario
from sim.trial import TrialRun

STEP_S = 0.001
TRUTH_RATE_HZ = 30.0


class World(Service):
    def __init__(
        self,
        robot: str,
        settings: Any,
        *,
        camera_size: tuple[int, int] | None = (424, 240),
        camera_rate: float = 30.0,
        feedback_rate: float = 1000.0,
        seed: int = 0,
        free_run: bool = False,
        speed: float = 1.0,
        held: str = "bottle",
        hand_model: str = "capsules",
        random_looks: bool = False,
        vary_hands: bool = False,
    ) -> None:
        super().__init__("world", [robot], settings)
        if vary_hands and hand_model != "capsules":
            raise ValueError("--vary-hands shapes the capsule hand; the mesh hand is built once")
        self.seed = seed
        # Each trial's look and hand shape come from its subject, act and index: a trial
        # run again looks the same.
        self.random_looks = random_looks
        self.vary_hands = vary_hands
        if not 0 < speed <= 1:
            raise ValueError(f"speed {speed} must lie in (0, 1]")
        self.free_run = free_run  # as fast as it goes (benchmarks), stamps still on sim time
        # Below 1, the world runs that much slower than the wall clock, as a world short of
        # CPU does: its stamps fall behind, its acts take longer in our time.
        self.speed = speed
        self.robot = robot
        self.lab = Lab(seed=seed, camera_size=camera_size, hand_model=hand_model, held=held)
        self.camera_rate = camera_rate if camera_size else 0.0
        self.feedback_period = 1.0 / feedback_rate
        self.lock = threading.Lock()
        self.sdh = hardware.SdhEmulator(np.degrees(self.lab.data.ctrl[self.lab.sdh_actuators]))
        self._sdh_setpoint_deg = np.degrees(self.lab.data.ctrl[self.lab.sdh_actuators])
        self.run_: TrialRun | None = None
        self.trial_info: dict[str, Any] = {}
        self.frame_id = 0
        self.frames = 0
        self.lab_start = self.lab.time
        self.wall_start_ns = time.time_ns()
        self.peak_force = 0.0
        self.pull_impulse = 0.0
        self.real_time_factor = 0.0
        self._reanchor = False

    # ---- clocks ------------------------------------------------------------------------
    def stamp_ns(self) -> int:
        return self.wall_start_ns + round((self.lab.time - self.lab_start) * 1e9)

    # ---- Zenoh --------------------------------------------------------------------------
    def setup(self) -> None:
        s = self.session
        self.truth = self.publisher(self.robot, "sim/truth")
        self.feedback_pub = s.declare_publisher(hardware.key(self.robot, "arm/feedback"))
        self.color_pub = s.declare_publisher(hardware.key(self.robot, "camera/color"))
        self.depth_pub = s.declare_publisher(hardware.key(self.robot, "camera/depth"))
        for name, handler in (
            (hardware.key(self.robot, "sdh"), self._on_sdh),
            (hardware.key(self.robot, "camera/intrinsics"), self._on_intrinsics),
            (f"{keys.robot_prefix(self.robot)}/sim/reset", self._on_reset),
            (f"{keys.robot_prefix(self.robot)}/sim/trial", self._on_trial),
            (f"{keys.robot_prefix(self.robot)}/sim/result", self._on_result),
        ):
            self.queryable(name, handler)
        for publisher in (self.feedback_pub, self.color_pub, self.depth_pub):
            self.declare(publisher)

    @staticmethod
    def _reply(query: zenoh.Query, body: dict[str, Any]) -> None:
        query.reply(query.key_expr, json.dumps(body), encoding=zenoh.Encoding.APPLICATION_JSON)

    def _on_sdh(self, query: zenoh.Query) -> None:
        line = query.payload.to_string() if query.payload is not None else ""
        with self.lock:
            reply = self.sdh.command(
                line,
                np.degrees(self.lab.finger_positions()),
                np.degrees(self.lab.finger_velocities()),
                self.lab.tactile(),
            )
        query.reply(query.key_expr, reply)

    def _on_intrinsics(self, query: zenoh.Query) -> None:
        if self.lab.camera_size is None:
            self._reply(query, {"error": "this world runs without a camera"})
            return
        k = self.lab.intrinsics()
        self._reply(
            query,
            {
                "width": k.width,
                "height": k.height,
                "fx": k.fx,
                "fy": k.fy,
                "cx": k.cx,
                "cy": k.cy,
                "depth_scale": 0.001,
            },
        )

    def _on_reset(self, query: zenoh.Query) -> None:
        grasp = query_parameters(query).get("grasp") or self.lab.held.grasps[0]
        if grasp not in HOLDING_GRASPS:
            self._reply(query, {"ok": False, "error": "grasp must be power or pinch"})
            return
        if grasp not in self.lab.held.grasps:
            held = self.lab.held
            error = f"the {held.name} is held in a {' or '.join(held.grasps)}"
            self._reply(query, {"ok": False, "error": error})
            return
        with self.lock:
            self._reset(grasp)
        # The grasp settles in real time; answer once it has, so a trial may follow at once.
        # The clock's re-anchoring comes first: a trial started before it would find the
        # clock jumping ahead under it, mid-act.
        deadline = time.monotonic() + 5.0
        while (self._reanchor or not self.lab.settled) and time.monotonic() < deadline:
            time.sleep(0.01)
        self._reply(
            query, {"ok": self.lab.settled, "object": self.lab.object_holder, "grasp": grasp}
        )

    def _reset(self, grasp: str | None = None) -> None:
        self.lab.reset(step=False, grasp=grasp)
        # The hand's set points, not its angles: the squeeze is the difference between them.
        fingers = np.degrees(self.lab.data.ctrl[self.lab.sdh_actuators])
        self.sdh = hardware.SdhEmulator(fingers, self.sdh.powered)
        self._sdh_setpoint_deg = fingers
        self.run_ = None
        self.trial_info = {}
        self.peak_force = self.pull_impulse = 0.0
        self._reanchor = True

    def _on_trial(self, query: zenoh.Query) -> None:
        params = query_parameters(query)
        who, action = params.get("subject") or "", params.get("action") or ""
        name = params.get("scenario") or ""
        trial: Trial | Scenario
        try:
            index = int(params.get("index") or 0)
            if not who:
                raise ValueError("a trial needs subject=…")
            if name:
                trial = plan_scenario(name, who, index)
                action = trial.parts[0].action
            elif action not in ACTIONS:
                raise ValueError(f"action must be one of {ACTIONS}")
            else:
                trial = plan_trial(subject(who), action, index)
        except ValueError as error:
            self._reply(query, {"ok": False, "error": str(error)})
            return
        with self.lock:
            if self.lab.object_holder != "robot" or not self.lab.settled:
                reason = (
                    "the grasp is settling"
                    if not self.lab.settled
                    else "the robot does not hold the object"
                )
                self._reply(query, {"ok": False, "error": reason})
                return
            look, shape = trial_variation(
                self.seed,
                who,
                f"scenario:{name}" if name else action,
                index,
                self.random_looks,
                self.vary_hands,
            )
            if look is not None:
                apply_appearance(self.lab, look)
            self.run_ = TrialRun(self.lab, trial, hand_shape=shape)
            self.peak_force = self.pull_impulse = 0.0
            start_ns = self.stamp_ns()
            first = trial.parts[0] if isinstance(trial, Scenario) else trial
            onset_ns = start_ns + round(first.onset_s * 1e9)
            self.trial_info = {
                "subject": who,
                "action": action,
                "index": index,
                "start_ns": start_ns,
                "onset_ns": None if action == "no-action" else onset_ns,
                "planned_onset_ns": onset_ns,  # when a no-action trial's receiver would act
                "ends_ns": start_ns + round(self.run_.duration_s * 1e9),
            }
            if isinstance(trial, Scenario):
                receiving = trial.receiving_onset_s
                self.trial_info |= {
                    "scenario": name,
                    "expect": trial.expect,
                    "receiving_onset_ns": None
                    if receiving is None
                    else start_ns + round(receiving * 1e9),
                }
            if look is not None:
                self.trial_info["look"] = dataclasses.asdict(look)
            if shape is not None:
                self.trial_info["hand_shape"] = dataclasses.asdict(shape)
        self._reply(query, {"ok": True, **self.trial_info})

    def _on_result(self, query: zenoh.Query) -> None:
        with self.lock:
            self._reply(query, self.result())

    def result(self) -> dict[str, Any]:
        run = self.run_
        released = self.lab.released_at
        return {
            **self.trial_info,
            "phase": run.phase() if run else "idle",
            "object": self.lab.object_holder,
            "now_ns": self.stamp_ns(),  # the world's clock, which lags ours on a loaded CPU
            "released_ns": None
            if released is None
            else self.wall_start_ns + round((released - self.lab_start) * 1e9),
            "peak_force_n": round(self.peak_force, 3),
            "pull_impulse_ns": round(self.pull_impulse, 4),
        }

    # ---- the real-time loop --------------------------------------------------------------
    def _advance(self) -> None:
        """One physics step, the SDH's axes and the receiver moving with it."""
        lab = self.lab
        self._sdh_setpoint_deg = self.sdh.setpoint(self._sdh_setpoint_deg, STEP_S)
        lab.set_finger_targets(np.radians(self._sdh_setpoint_deg))
        if self.run_ is not None and self.run_.t < self.run_.duration_s:
            self.run_.tick(STEP_S)
            if lab.object_holder == "robot":
                force = lab.receiver_force
                self.peak_force = max(self.peak_force, float(np.linalg.norm(force)))
                self.pull_impulse += max(0.0, float(force[0])) * STEP_S
        else:
            lab.receiver_force[:] = 0
            lab.step(STEP_S)

    def _publish_feedback(self) -> None:
        lab = self.lab
        feedback = hardware.kortex_feedback(
            self.frame_id,
            self.stamp_ns(),
            lab.joint_positions(),
            lab.joint_velocities(),
            lab.joint_torques(),
            lab.wrist_wrench(),
        )
        self.frame_id += 1
        self.feedback_pub.put(msgpack.packb(feedback))

    def _publish_frames(self) -> None:
        colour, depth = self.lab.render()
        stamp = self.stamp_ns()
        height, width = depth.shape
        self.color_pub.put(
            msgpack.packb(
                {
                    "stamp_ns": stamp,
                    "width": width,
                    "height": height,
                    "encoding": "rgb8",
                    "data": colour.tobytes(),
                }
            )
        )
        self.depth_pub.put(
            msgpack.packb(
                {
                    "stamp_ns": stamp,
                    "width": width,
                    "height": height,
                    "encoding": "16UC1",
                    "data": depth.astype("<u2").tobytes(),
                }
            )
        )
        self.frames += 1

    def _publish_truth(self) -> None:
        run, info = self.run_, self.trial_info
        tips = (
            run.fingertips_camera()
            if run is not None and self.lab.camera_size
            else np.zeros((0, 3))
        )
        self.truth.publish(
            stamp_ns=self.stamp_ns(),
            subject=info.get("subject", ""),
            action=run.trial.action if run else info.get("action", "no-action"),
            phase=run.phase() if run else "idle",
            onset_ns=info.get("onset_ns") if run and run.onset_time() is not None else None,
            object=self.lab.object_holder,
            fingertips=[list(map(float, p)) for p in tips],
        )

    def _anchor_clock(self) -> float:
        """Tie the lab's clock to the wall clock now; returns the monotonic start.

        At start and at every reset (no receiver acting), so that time the world lost to a
        stalled CPU never accumulates from trial to trial: stamps jump ahead by the lag, never
        back.
        """
        previous = self.stamp_ns() if self.frame_id else 0
        self.wall_start_ns = max(time.time_ns(), previous + 1_000_000)
        self.lab_start = self.lab.time
        self._reanchor = False
        return time.monotonic()

    def loop(self) -> None:
        started = run_started = self._anchor_clock()
        run_lab_start = self.lab.time
        next_feedback = next_frame = next_truth = 0.0
        last_holder = self.lab.object_holder
        while not self.stop_event.is_set():
            if self._reanchor:
                with self.lock:
                    if self.free_run:
                        self._reanchor = False  # its stamps stay on sim time: no anchor
                    else:
                        started = self._anchor_clock()
                        next_feedback = next_frame = next_truth = 0.0
            due = (time.monotonic() - started) * self.speed
            if self.free_run:
                due = self.lab.time - self.lab_start + 0.05
            while (
                self.lab.time - self.lab_start < due
                and not self._reanchor  # a reset: catching up on the old anchor is moot
                and not self.stop_event.is_set()
            ):
                with self.lock:
                    self._advance()
                    elapsed = self.lab.time - self.lab_start
                    if elapsed >= next_feedback:
                        # A reset teleports arm and bottle: not an act of anyone's. The arm's
                        # stream pauses while the grasp settles, so consumers see a gap (a new
                        # stream) rather than a jolt they would take for a receiver's touch.
                        if self.lab.settled:
                            self._publish_feedback()
                        next_feedback += self.feedback_period
                    if self.camera_rate and elapsed >= next_frame:
                        self._publish_frames()
                        next_frame += 1.0 / self.camera_rate
                    if elapsed >= next_truth or self.lab.object_holder != last_holder:
                        self._publish_truth()
                        next_truth = elapsed + 1.0 / TRUTH_RATE_HZ
                        last_holder = self.lab.object_holder
            wall = time.monotonic() - started
            self.real_time_factor = (self.lab.time - run_lab_start) / max(
                time.monotonic() - run_started, 1e-9
            )
            if not self.free_run:
                next_step_wall = (self.lab.time - self.lab_start + STEP_S) / self.speed
                time.sleep(max(0.0, next_step_wall - wall))

    def status_extra(self) -> dict[str, Any]:
        return {
            "real_time_factor": round(self.real_time_factor, 3),
            "frames": self.frames,
            "feedback_frames": self.frame_id,
            "trial": self.result(),
        }

    def teardown(self) -> None:
        self.lab.close()
