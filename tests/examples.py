"""One valid example of every schema, for round trips and mutation tests."""

import math

from common import schemas, vocabulary

HEAD = {"stamp_ns": 1_765_000_000_000_000_000, "seq": 3, "robot": "gen3"}
J7 = list(schemas.JOINT_NAMES)


def examples() -> list[schemas.Message]:
    probs = {label: 0.0 for label in vocabulary.ACTION_LABELS}
    probs["pull"] = 0.9
    probs["hold"] = 0.1
    return [
        schemas.JointState(
            **HEAD,
            name=J7,
            position=[0.1] * 7,
            velocity=[0.0] * 7,
            effort=[1.5, -2.0, 0.3, 4.0, 0.1, 0.2, 0.0],
        ),
        schemas.CompressedImage(**HEAD, format="jpeg", width=4, height=2, data=b"\xff\xd8\xff"),
        schemas.DepthImage(**HEAD, width=4, height=2, encoding="16UC1", data=bytes(16)),
        schemas.CameraInfo(
            **HEAD,
            width=424,
            height=240,
            fx=300.0,
            fy=300.0,
            cx=212.0,
            cy=120.0,
            depth_scale=0.001,
            frame="camera_color_optical",
        ),
        schemas.Tactile(**HEAD, pads=[[[0] * 6 for _ in range(13)] for _ in range(6)]),
        schemas.GripperState(**HEAD, joints=[0.0] * 7, grasp="pinch", holding=True),
        schemas.GripperCommand(**HEAD, command="release", decision_seq=12, issuer="fusion"),
        schemas.TorqueWindow(
            **HEAD,
            onset_ns=10,
            rate_hz=40.0,
            joints=J7,
            effort=[[0.0] * 40 for _ in range(7)],
            complete=True,
        ),
        schemas.ActionEstimate(
            **HEAD,
            onset_ns=10,
            window_end_ns=20,
            label="pull",
            probs=probs,
            complete=False,
            model="fcn-1",
            latency_ms=1.2,
        ),
        schemas.FingertipDetections(
            **HEAD,
            frame_stamp_ns=5,
            boxes=[[1.0, 2.0, 10.0, 12.0, 0.9, 1.0], [3.0, 4.0, 8.0, 9.0, 0.8, 0.0]],
            points=[[0.01, 0.02, 0.2], [math.nan] * 3],
            grasped=False,
            model="ssd-lite",
        ),
        schemas.ReleaseDecision(
            **HEAD,
            release=True,
            policy="fusion",
            reason="pull and grasped",
            action="pull",
            grasped=True,
            evidence_stamps={"action": 9, "fingertips": 8},
            onset_ns=1,
            latency_ms=240.0,
        ),
        schemas.GroundTruth(
            **HEAD,
            subject="s07",
            action="pull",
            phase="acting",
            onset_ns=None,
            object="robot",
            fingertips=[[0.0, 0.0, 0.25]],
        ),
        schemas.Wrench(**HEAD, force=[4.0, 0.5, 1.0], torque=[0.0, 0.1, 0.0], source="ft_sensor"),
    ]
