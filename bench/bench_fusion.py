"""Pipeline overhead: the last sample's stamp → the release decision, real processes.

A router, ``torque_classifier`` and ``fusion --policy fusion`` run as separate processes.
This process plays the arm and the camera: for each trial it publishes the joint torques
of a simulated receiver's act (study subjects, pinch grasp, simulated here in batch at
40 Hz) as ``joint_states`` stamped at the moment each goes out, as a driver would, plus
``gripper/state`` at 50 Hz and grasped ``fingertips`` frames at 30 Hz (the detector's
output, published 20 ms after the frame's stamp), and holds the liveliness tokens of the
arm, gripper and detector. Overhead = the decision's arrival here − the newest evidence
stamp it names (the joint state that closed the classified window, or a newer frame):
classification, transport and fusion together; fusion's own figure (publication − newest
evidence stamp, from its status) and the classifier's (window end → publication) beside it.
Target (issue 6): p99 ≤ 10 ms.

Run: .venv/bin/python -m bench.bench_fusion [--trials 30]
"""

import argparse
import json
import threading
import time

import numpy as np
import zenoh

from bench._harness import handover, percentile, result, router
from common import gen3, keys, schemas
from common.session import ZenohSettings, open_session

ROBOT = "bench"
RECEIVE = ("hold", "pull", "pull-up")


def simulate(trials: int) -> list[tuple[float, np.ndarray]]:
    """Per trial: the onset's time in the trial and the 40 Hz torques (N × 7)."""
    from sim.lab import Lab
    from sim.receiver import STUDY_SUBJECTS, plan_trial, subject
    from sim.trial import TICK_S, TrialRun

    lab = Lab(camera_size=None)
    out = []
    for i in range(trials):
        trial = plan_trial(subject(STUDY_SUBJECTS[i % 30]), RECEIVE[i % 3], 0)
        lab.reset(keep_clock=False, grasp="pinch")
        run, samples, next_sample = TrialRun(lab, trial), [], 0.0
        while run.t < trial.onset_s + 1.2:
            if run.t >= next_sample - 1e-9:
                samples.append(lab.joint_torques())
                next_sample += 0.025
            run.tick(TICK_S)
        out.append((trial.onset_s, np.asarray(samples)))
    return out


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--trials", type=int, default=30)
    parser.add_argument("--slop-ms", type=float, default=None, help="fusion's pairing slop")
    args = parser.parse_args()
    print(f"simulating {args.trials} receiving acts …", flush=True)
    acts = simulate(args.trials)
    overheads, latencies, keeps = [], [], 0
    newest_kinds: list[str] = []
    arrived: list[tuple[int, schemas.ReleaseDecision]] = []
    lock = threading.Lock()

    def on_decision(sample: zenoh.Sample) -> None:
        now = time.time_ns()
        decision = schemas.decode(sample.payload.to_bytes(), schemas.ReleaseDecision)
        with lock:
            arrived.append((now, decision))

    with router() as endpoint:
        procs = [
            handover("torque_classifier", "--robot", ROBOT, "--connect", endpoint),
            handover(
                "fusion",
                "--robot",
                ROBOT,
                "--connect",
                endpoint,
                "--policy",
                "fusion",
                *(["--slop-ms", str(args.slop_ms)] if args.slop_ms is not None else []),
            ),
        ]
        session = open_session(ZenohSettings(connect=[endpoint]))
        tokens = [
            session.liveliness().declare_token(keys.alive_key(ROBOT, s))
            for s in ("robot_bridge", "gripper", "fingertip_detector")
        ]
        session.declare_subscriber(keys.topic_key(ROBOT, "decision"), on_decision)
        classified_ms: list[float] = []
        session.declare_subscriber(
            keys.topic_key(ROBOT, "action"),
            lambda sample: classified_ms.append(
                schemas.decode(sample.payload.to_bytes(), schemas.ActionEstimate).latency_ms
            ),
        )
        pubs = {
            t: session.declare_publisher(keys.topic_key(ROBOT, t))
            for t in ("joint_states", "gripper/state", "fingertips")
        }
        seq = dict.fromkeys(pubs, 0)

        def put(topic: str, message_type: type, stamp: int, **fields: object) -> None:
            message = message_type(stamp_ns=stamp, seq=seq[topic], robot=ROBOT, **fields)
            seq[topic] += 1
            pubs[topic].put(schemas.encode(message))

        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            replies = list(session.liveliness().get(f"handover/{ROBOT}/alive/*", timeout=1.0))
            if len(replies) >= 5:
                break
            time.sleep(0.5)
        frames: list[int] = []
        for index, (onset_s, torques) in enumerate(acts):
            grasp = "pinch"
            with lock:
                arrived.clear()
            start = time.monotonic_ns()
            start_wall = time.time_ns()
            next_gripper = next_frame = 0.0
            released_at: float | None = None
            for k, effort in enumerate(torques):
                due = start + k * 25_000_000
                while (now := time.monotonic_ns()) < due:
                    t = (now - start) / 1e9
                    if t >= next_gripper:
                        put(
                            "gripper/state",
                            schemas.GripperState,
                            time.time_ns(),
                            joints=[0.0] * 7,
                            grasp=grasp,
                            holding=True,
                        )
                        next_gripper += 0.02
                    if t >= next_frame + 0.02:  # a frame, 20 ms after its stamp
                        stamp = start_wall + round(next_frame * 1e9)
                        grasped = next_frame >= onset_s - 0.2
                        tips = 4 if grasped else 0
                        put(
                            "fingertips",
                            schemas.FingertipDetections,
                            stamp,
                            frame_stamp_ns=stamp,
                            boxes=[[5.0, 5.0, 9.0, 9.0, 0.9, float(j == 0)] for j in range(tips)],
                            points=[[0.0, 0.0, 0.3]] * tips,
                            grasped=grasped,
                            model="bench",
                        )
                        frames.append(stamp)
                        next_frame += 1 / 30
                    time.sleep(0.0005)
                put(
                    "joint_states",
                    schemas.JointState,
                    time.time_ns(),
                    name=list(schemas.JOINT_NAMES),
                    # The pose the torques were simulated at: the wrench model reads it.
                    position=list(gen3.Q_HANDOVER),
                    velocity=[0.0] * 7,
                    effort=effort.tolist(),
                )
                with lock:
                    released = [(t, d) for t, d in arrived if d.release]
                if released and released_at is None:
                    released_at = k
                    grasp = "releasing"  # the hand opens: the handover is over
            with lock:
                decisions = list(arrived)
            release = next(((t, d) for t, d in decisions if d.release), None)
            if release is None:
                keeps += 1
                print(
                    f"trial {index}: no release ({decisions[-1][1].reason if decisions else '-'})"
                )
            else:
                t, d = release
                evidence = {k: s for k, s in d.evidence_stamps.items() if k != "gripper/state"}
                kind = max(evidence, key=lambda k: evidence[k])
                newest_kinds.append("frame" if kind.startswith("fingertips") else "arm")
                overheads.append((t - evidence[kind]) / 1e6)
                latencies.append((d.stamp_ns - (start_wall + round(onset_s * 1e9))) / 1e6)
            time.sleep(0.4)  # a gap: the classifier's stream starts afresh
        status: dict = {}
        for reply in session.get(keys.status_key(ROBOT, "fusion"), timeout=3.0):
            if reply.ok is not None:
                status = json.loads(reply.ok.payload.to_bytes())
        for token in tokens:
            token.undeclare()
        session.close()
        for proc in procs:
            proc.terminate()
            proc.wait(10)
    print(f"{len(overheads)} releases of {len(acts)} receiving acts; {keeps} kept")
    arm = [o for o, k in zip(overheads, newest_kinds, strict=True) if k == "arm"]
    print(
        f"newest evidence: the arm's last sample in {len(arm)}, a frame in "
        f"{len(overheads) - len(arm)}; overhead where it was the arm's: "
        + (f"p50 {percentile(arm, 50):.2f} ms, max {max(arm):.2f} ms" if arm else "-")
    )
    print(
        f"fusion's own: newest evidence stamp → publication p50 {status.get('overhead_ms_p50')} "
        f"ms, p99 {status.get('overhead_ms_p99')} ms; torque_classifier: window end → "
        f"publication p50 {percentile(classified_ms, 50):.2f} ms, "
        f"p99 {percentile(classified_ms, 99):.2f} ms"
    )
    result(
        bench="fusion_overhead",
        trials=len(acts),
        releases=len(overheads),
        overhead_ms_p50=round(percentile(overheads, 50), 2),
        overhead_ms_p99=round(percentile(overheads, 99), 2),
        overhead_ms_max=round(max(overheads), 2),
        latency_from_onset_ms_median=round(percentile(latencies, 50), 1),
        published_overhead_ms_p99=status.get("overhead_ms_p99"),
    )


if __name__ == "__main__":
    main()
