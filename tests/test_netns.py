"""Separate machines: the router, the arm side and the perception side each in their own
Linux network namespace, joined to the router's by veth links; a handover end to end.

The arm side (world, robot_bridge, gripper) and the perception side (torque_classifier,
fingertip_detector, fusion) can reach only the router's namespace, never each other, so
every sample crosses the router as it would between hosts. The test drives trials from the
host through a third link. Needs root and ``ip``; only namespaces the test made are touched.
"""

import os
import shutil
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from common import keys, schemas
from common.session import ZenohSettings, open_session
from tests.conftest import free_port, wait_listening
from tools.experiment import run_trial
from tools.lab_client import Lab, wait_for_pipeline

pytestmark = [
    pytest.mark.timeout(300),
    pytest.mark.skipif(
        os.geteuid() != 0 or shutil.which("ip") is None, reason="network namespaces need root"
    ),
]
VISION_TRIES = 3
SUBNET = "10.231"  # 10.231.{0,1,2}.0/24: host–router, router–arm, router–perception


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True)


@pytest.fixture
def namespaces() -> Iterator[dict[str, str]]:
    tag = f"ho{os.getpid() % 100000}"
    names = {"router": f"{tag}r", "arm": f"{tag}a", "perception": f"{tag}p"}
    links = {"tag": tag}
    try:
        for name in names.values():
            _ip("netns", "add", name)
            _ip("-n", name, "link", "set", "lo", "up")
        # host ↔ router
        _ip("link", "add", f"{tag}h0", "type", "veth", "peer", "name", f"{tag}r0")
        _ip("link", "set", f"{tag}r0", "netns", names["router"])
        _ip("addr", "add", f"{SUBNET}.0.1/24", "dev", f"{tag}h0")
        _ip("link", "set", f"{tag}h0", "up")
        _ip("-n", names["router"], "addr", "add", f"{SUBNET}.0.2/24", "dev", f"{tag}r0")
        _ip("-n", names["router"], "link", "set", f"{tag}r0", "up")
        for index, side in ((1, "arm"), (2, "perception")):
            near, far = f"{tag}r{index}", f"{tag}{side[0]}0"
            _ip("link", "add", near, "type", "veth", "peer", "name", far)
            _ip("link", "set", near, "netns", names["router"])
            _ip("link", "set", far, "netns", names[side])
            _ip("-n", names["router"], "addr", "add", f"{SUBNET}.{index}.1/24", "dev", near)
            _ip("-n", names["router"], "link", "set", near, "up")
            _ip("-n", names[side], "addr", "add", f"{SUBNET}.{index}.2/24", "dev", far)
            _ip("-n", names[side], "link", "set", far, "up")
        yield {**names, **links}
    finally:
        for name in names.values():
            subprocess.run(["ip", "netns", "del", name], capture_output=True)
        subprocess.run(["ip", "link", "del", f"{tag}h0"], capture_output=True)


def _in(names: dict[str, str], side: str) -> list[str]:
    return ["ip", "netns", "exec", names[side]]


def test_a_handover_across_namespaces_and_through_a_network_cut(
    namespaces, spawn, tmp_path: Path
) -> None:
    port = free_port()
    router = spawn("router", "--listen", f"tcp/0.0.0.0:{port}", prefix=_in(namespaces, "router"))
    wait_listening(router, port, f"{SUBNET}.0.2")
    arm = ["--connect", f"tcp/{SUBNET}.1.1:{port}"]
    perception = ["--connect", f"tcp/{SUBNET}.2.1:{port}"]
    for name in ("world", "robot_bridge", "gripper"):
        spawn(name, *arm, prefix=_in(namespaces, "arm"))
    spawn("torque_classifier", *perception, prefix=_in(namespaces, "perception"))
    spawn(
        "fingertip_detector", "--grasp", "pinch", *perception, prefix=_in(namespaces, "perception")
    )
    spawn("fusion", "--policy", "fusion", *perception, prefix=_in(namespaces, "perception"))
    # The two sides cannot reach each other: only the router joins them.
    blocked = subprocess.run(
        [*_in(namespaces, "arm"), "ping", "-c", "1", "-W", "1", f"{SUBNET}.2.2"],
        capture_output=True,
    )
    assert blocked.returncode != 0
    session = open_session(
        ZenohSettings(connect=[f"tcp/{SUBNET}.0.2:{port}"], connect_timeout_s=20)
    )
    lab = Lab(session, "gen3")
    try:
        wait_for_pipeline(lab, timeout_s=120)
        pull, first_misses = _first_taken(lab, "s01", 0, tmp_path / "pull")
        push = run_trial(lab, "fusion", "s01", "push", 0, "pinch", tmp_path / "push.mcap")
        cuts = {}
        for index, side in ((2, "perception"), (1, "arm")):
            cut = LinkCut(namespaces["router"], f"{namespaces['tag']}r{index}", lab)
            row = run_trial(
                lab,
                "fusion",
                "s02",
                "pull",
                index,
                "pinch",
                tmp_path / f"cut-{side}.mcap",
                on_start=cut.schedule,
            )
            cut.done.wait(10)
            after, misses = _first_taken(lab, "s02", 10 * index, tmp_path / f"after-{side}")
            cut.close()
            fusion = lab.status("fusion") or {}
            seen = {k: fusion.get(k) for k in ("state", "last_reason", "alive", "decisions")}
            cuts[side] = (cut, row, after, seen, misses)
    finally:
        lab.close()
        session.close()
    assert pull["success"] and pull["outcome"] == "taken", (pull, first_misses)
    assert push["success"] and push["outcome"] == "kept", push
    for side, (cut, row, after, fusion, misses) in cuts.items():
        where = (
            f"link to the {side} side cut: {row}; after it: {after}, missed by vision first: "
            f"{misses}; releases {cut.releases}; fusion after both: {fusion}"
        )
        assert cut.down_s is not None and cut.up_s is not None, where
        assert after["success"] and after["outcome"] == "taken", where
        # Nothing released while the link was down, nor on the stalled samples that arrive
        # late, in a burst, when it comes back. The act of the cut may still be released
        # once the link is back, on evidence fresh on the robot's clock (the receiver is
        # still pulling: a slower early decision than the thesis network's lands there);
        # the next trial's release is the one other release seen.
        assert cut.releases and all(seen > cut.up_s for seen, _ in cut.releases), where
        assert all("inputs fresh" in release.reason for _, release in cut.releases), where
        others = [r for _, r in cut.releases if r.onset_ns - cut.onset_ns > 2e9]
        assert len(others) == 1 and len(cut.releases) <= 2, where
        assert row["outcome"] in ("taken", "kept"), where


def _first_taken(lab: Lab, subject: str, first_index: int, stem: Path) -> tuple[dict, list[dict]]:
    """The first of up to VISION_TRIES pulls that is taken, and the ones missed before it.

    A pull may be missed before it only by vision: the detector's frame fresh, its
    fingertips not around the object (the thesis's detector alone is right on 79 % of
    trials, and which frame meets the trigger depends on the machine's load). A miss for a
    stale or missing input is returned as the row, so the test fails on it.
    """
    misses: list[dict] = []
    for index in range(first_index, first_index + VISION_TRIES):
        row = run_trial(
            lab, "fusion", subject, "pull", index, "pinch", Path(f"{stem}-{index}.mcap")
        )
        reason = row["reason"] or ""
        vision_only = "not grasped (" in reason and not any(
            word in reason for word in ("stale:", "missing:")
        )
        if row["outcome"] == "taken" or not vision_only:
            return row, misses
        misses.append(row)
    return row, misses


class LinkCut:
    """Takes a link of the router's namespace down for 2 s from 0.1 s after the onset."""

    def __init__(self, namespace: str, link: str, lab: Lab) -> None:
        self.namespace, self.link = namespace, link
        self.down_s: float | None = None
        self.up_s: float | None = None
        self.releases: list[tuple[float, schemas.ReleaseDecision]] = []
        self.done = threading.Event()
        self._subscriber = lab.session.declare_subscriber(
            keys.topic_key(lab.robot, "decision"), self._on_decision
        )

    def _on_decision(self, sample: zenoh.Sample) -> None:
        decision = schemas.decode(sample.payload.to_bytes(), schemas.ReleaseDecision)
        if decision.release:  # when it reaches the host: it crossed the router's namespace
            self.releases.append((time.monotonic(), decision))

    def schedule(self, info: dict) -> None:
        self.onset_ns = info["planned_onset_ns"]
        planned_s = (info["planned_onset_ns"] - info["start_ns"]) / 1e9
        threading.Timer(planned_s + 0.1, self._cut).start()

    def _cut(self) -> None:
        _ip("-n", self.namespace, "link", "set", self.link, "down")
        self.down_s = time.monotonic()
        time.sleep(2.0)
        _ip("-n", self.namespace, "link", "set", self.link, "up")
        self.up_s = time.monotonic()
        self.done.set()

    def close(self) -> None:
        self._subscriber.undeclare()
