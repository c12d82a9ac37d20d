"""The object catalogue: the world holds and hands over each object, the rule follows it."""

import json
import time

import numpy as np
import pytest

from common import gen3, keys, schemas
from common.objects import CATALOGUE, held_object
from services.fingertip_detector.grasp_rule import FINGER, THUMB, grasped, object_planes
from services.gripper.control import OPEN_POSE_DEG
from tests.conftest import alive_tokens, query_json, wait_for

OBJECTS = tuple(CATALOGUE)


def test_the_catalogue_holds_lab_md_objects_with_the_bottle_of_the_thesis() -> None:
    assert set(OBJECTS) == {"bottle", "can", "mug", "box", "book"}
    bottle = held_object("bottle")
    assert bottle.half_width == gen3.BOTTLE_RADIUS and bottle.height == gen3.BOTTLE_HEIGHT
    assert bottle.mass == gen3.BOTTLE_MASS
    for item in CATALOGUE.values():
        assert 0.1 <= item.mass <= 1.5  # LAB.md §7
        assert min(item.inertia_diagonal()) > 0
    with pytest.raises(ValueError, match="must be one of"):
        held_object("anvil")


def test_the_planes_are_the_held_objects_faces() -> None:
    bottle, book = object_planes("power", "bottle"), object_planes("power", "book")
    assert book.half_depth - bottle.half_depth == pytest.approx(0.075 - 0.0325)
    # A thumb and two fingers 8 cm before the centre, one each side: on the book's far
    # half (it is held out edge first), not on the bottle.
    centre, normal, lateral = (np.asarray(v) for v in (book.centre, book.normal, book.lateral))
    tips = np.array([centre - 0.08 * normal + side * 0.02 * lateral for side in (1, -1, -1)])
    classes = np.array([THUMB, FINGER, FINGER])
    assert grasped(tips, classes, book) and not grasped(tips, classes, bottle)


@pytest.fixture(scope="module")
def labs():
    from sim.lab import Lab

    made = {name: Lab(held=name) for name in OBJECTS}
    yield made
    for lab in made.values():
        lab.close()


@pytest.mark.parametrize("grasp", ["power", "pinch"])
@pytest.mark.parametrize("name", OBJECTS)
def test_each_object_is_held_and_a_grasp_on_it_halts(labs, name, grasp) -> None:
    from services.gripper.control import PINCH, POWER, GraspController, is_holding

    lab = labs[name]
    if grasp not in lab.held.grasps:
        with pytest.raises(ValueError, match="held in a pinch"):
            lab.reset(grasp=grasp)
        return
    lab.reset(grasp=grasp, keep_clock=False)
    lab.step(1.0)
    assert lab.object_holder == "robot" and is_holding(lab.tactile())
    # A reset leaves the hand where the grasp controller halts (tools/calibrate_grasps.py):
    # a grasp command from there halts too.
    controller = GraspController(POWER if grasp == "power" else PINCH)
    setpoint = np.degrees(lab.data.ctrl[lab.sdh_actuators])
    for _ in range(400):  # 8 s at the gripper's 50 Hz, as tests/test_gripper.py allows
        setpoint = controller.step(lab.tactile(), setpoint, 0.02)
        if controller.done:
            break
        lab.set_finger_targets(np.radians(setpoint))
        lab.step(0.02)
    assert controller.done and lab.object_holder == "robot"


@pytest.mark.parametrize("name", OBJECTS)
def test_each_object_goes_to_a_pulling_receiver_and_falls_if_let_go_on_a_push(
    labs, name: str
) -> None:
    from sim.receiver import plan_trial, subject
    from sim.trial import TrialRun

    lab = labs[name]
    for action, expected in (("push", {"falling", "dropped"}), ("pull", {"human"})):
        lab.reset(keep_clock=False)  # the object's first grasp: a pinch for the book
        trial = plan_trial(subject("s02"), action, 0)
        run = TrialRun(lab, trial)
        while run.t < trial.onset_s + 1.2:
            run.tick()
        assert lab.object_holder == "robot", (name, action)  # the act alone takes nothing
        lab.set_finger_targets(np.radians(OPEN_POSE_DEG))  # the hand opens, as on a release
        lab.step(1.0)
        assert lab.object_holder in expected, (name, action)


@pytest.mark.parametrize("name", OBJECTS)
def test_the_receivers_fingertips_make_the_grasp_on_each_object(name: str) -> None:
    from services.fingertip_detector.grasp_rule import fingertip_points
    from sim.frames import FrameSource
    from sim.receiver import plan_trial, subject

    source = FrameSource(held=name)
    try:
        camera = source.lab.intrinsics()
        trial = plan_trial(subject("s01"), "hold", 0)
        (frame,) = source.trial_frames(trial, [trial.onset_s + 0.3])
        boxes = np.array(
            [[*t.box, 1.0, THUMB if t.name == "thumb" else FINGER] for t in frame.fingertips]
        ).reshape(-1, 6)
        points = fingertip_points(boxes, frame.depth, camera.fx, camera.fy, camera.cx, camera.cy)
        assert grasped(points, boxes[:, 5].astype(int), object_planes("power", name)), name
    finally:
        source.close()


def test_world_and_gripper_hand_over_a_book_and_the_detector_follows(router, client, spawn) -> None:
    spawn("world", "--connect", router, "--camera", "none", "--object", "book")
    gripper = spawn("gripper", "--connect", router, "--object", "book")
    detector = spawn("fingertip_detector", "--connect", router)
    for service in ("world", "gripper", "fingertip_detector"):
        wait_for(lambda s=service: alive_tokens(client, f"handover/gen3/alive/{s}"), 60)
    assert query_json(client, "handover/gen3/sim/reset?grasp=pinch", timeout=5)["ok"]
    states: list[schemas.GripperState] = []
    subscriber = client.declare_subscriber(
        "handover/gen3/gripper/state", lambda s: states.append(schemas.decode(s.payload.to_bytes()))
    )
    commands = client.declare_publisher(keys.topic_key("gen3", "gripper/command"))
    head = {"robot": "gen3", "issuer": "test"}

    def command(seq: int, name: str, decision: int) -> bytes:
        return schemas.encode(
            schemas.GripperCommand(
                **head, stamp_ns=time.time_ns(), seq=seq, command=name, decision_seq=decision
            )
        )

    commands.put(command(0, "grasp_pinch", -1))
    wait_for(lambda: states and states[-1].grasp == "pinch" and states[-1].holding, 15)
    assert states[-1].object == "book"
    wait_for(
        lambda: (
            query_json(client, "handover/gen3/status/fingertip_detector")["object"]
            == {"gen3": "book"}
        ),
        10,
    )
    trial = query_json(client, "handover/gen3/sim/trial?subject=s05;action=pull;index=1", 5)
    assert trial["ok"], trial
    wait_for(lambda: query_json(client, "handover/gen3/sim/result")["phase"] == "acting", 10)
    time.sleep(0.8)
    decisions = client.declare_publisher(keys.topic_key("gen3", "decision"))
    decisions.put(
        schemas.encode(
            schemas.ReleaseDecision(
                stamp_ns=time.time_ns(), seq=7, robot="gen3", release=True, policy="fusion",
                reason="test", action="pull", grasped=True, evidence_stamps={}, onset_ns=1,
                latency_ms=1.0,
            )
        )
    )  # fmt: skip
    time.sleep(0.2)
    commands.put(command(1, "release", 7))
    wait_for(lambda: query_json(client, "handover/gen3/sim/result")["object"] != "robot", 5)
    result = query_json(client, "handover/gen3/sim/result")
    assert result["object"] == "human", json.dumps(result)
    # A gripper state naming an object the catalogue lacks: counted, and no plane is known.
    assert gripper.terminate() == 0
    strange = client.declare_publisher(keys.topic_key("gen3", "gripper/state"))
    strange.put(
        schemas.encode(
            schemas.GripperState(
                robot="gen3", seq=0, stamp_ns=time.time_ns(), joints=[0.0] * 7, grasp="pinch",
                holding=True, object="anvil",
            )
        )
    )  # fmt: skip
    wait_for(
        lambda: query_json(client, "handover/gen3/status/fingertip_detector")["rejected"] >= 1, 10
    )
    status = query_json(client, "handover/gen3/status/fingertip_detector")
    assert status["object"] == {"gen3": None}
    subscriber.undeclare()
    assert detector.terminate() == 0
