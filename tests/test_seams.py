"""The seams new work plugs into: the vocabulary, settings as flags, backends by name, the
policy table, the service base's rolling figures."""

import argparse
import json
import typing
from dataclasses import dataclass
from pathlib import Path

import pytest

from common import schemas
from common.counters import RollingStats
from common.flags import add_flags, build, given_flags, setting
from common.registry import BackendError, Registry
from common.vocabulary import ACTION_LABELS, HOLDING_GRASPS, POLICIES, Action, Grasp, Policy
from services.fusion.__main__ import parse
from services.fusion.policies import BASE_SERVICES, MODALITIES, POLICY_TABLE
from services.gripper.hands import HANDS, SdhConfig
from services.robot_bridge.arms import ARMS, KortexConfig
from services.robot_bridge.cameras import CAMERAS


# ---- the vocabulary ---------------------------------------------------------------------
def test_each_vocabulary_member_is_its_wire_string() -> None:
    assert Action.PULL_UP == "pull-up" and f"{Action.NO_ACTION}" == "no-action"
    assert {"pull-up": 1}[Action.PULL_UP] == 1
    assert list(ACTION_LABELS) == ["no-action", "bump", "push", "hold", "pull", "pull-up"]
    assert set(HOLDING_GRASPS) == {"power", "pinch"}
    assert "force+vision" in POLICIES


def test_the_payload_schemas_take_their_names_from_the_vocabulary() -> None:
    grasp = typing.get_type_hints(schemas.GripperState)["grasp"]
    assert grasp is Grasp
    state = schemas.GripperState(
        stamp_ns=1, seq=0, robot="gen3", joints=[0.0] * 7, grasp="pinch", holding=True
    )
    decoded = schemas.decode(schemas.encode(state))
    assert decoded.grasp == Grasp.PINCH and decoded.grasp == "pinch"
    with pytest.raises(schemas.SchemaError, match="Invalid enum value 'punch'"):
        schemas.decode(schemas.encode(state).replace(b"pinch", b"punch"))


# ---- settings as flags ------------------------------------------------------------------
@dataclass(frozen=True)
class Inner:
    gain: float = setting(2.0, "a gain")


@dataclass(frozen=True)
class Outer:
    policy: Policy = setting(Policy.FUSION, "which policy")
    count: int = setting(3, "how many")
    early: bool = setting(True, "act early")
    name: str = setting("x", "a name", env="TEST_SEAMS_NAME", aliases=("--old-name",))
    hidden: int = setting(7, "not a flag", flag=False)
    inner: Inner = Inner()

    def __post_init__(self) -> None:
        if self.count < 1:
            raise ValueError("count must be at least 1")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser()
    add_flags(parser, Outer)
    return parser


def test_flags_come_from_the_fields_names_types_defaults_and_help() -> None:
    parser = _parser()
    text = parser.format_help()
    assert "--count N" in text and "how many (default 3)" in text
    assert "--no-early" in text and "--inner-gain X" in text and "--hidden" not in text
    args = parser.parse_args(["--count", "5", "--no-early", "--inner-gain", "0.5"])
    assert given_flags(args, Outer) == {"count": 5, "early": False, "inner": {"gain": 0.5}}
    with pytest.raises(SystemExit):
        parser.parse_args(["--count", "many"])
    with pytest.raises(SystemExit):
        parser.parse_args(["--policy", "magic"])


def test_a_flag_not_given_is_taken_from_its_environment_variable_then_its_default(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    parser = _parser()
    assert build(Outer, parser.parse_args([])).name == "x"
    monkeypatch.setenv("TEST_SEAMS_NAME", "from-env")
    assert build(Outer, parser.parse_args([])).name == "from-env"
    assert build(Outer, parser.parse_args(["--old-name", "flag"])).name == "flag"


def test_settings_check_themselves_when_built_from_flags() -> None:
    with pytest.raises(ValueError, match="count must be at least 1"):
        build(Outer, _parser().parse_args(["--count", "0"]))


def test_fusion_reads_defaults_then_its_json_file_then_its_flags(tmp_path: Path) -> None:
    config = tmp_path / "fusion.json"
    config.write_text(json.dumps({"max_age_ms": 250, "force": {"threshold_n": 4.5}}))
    _, _, settings = parse(["--config", str(config), "--slop-ms", "40"])
    assert (settings.max_age_ms, settings.slop_ms, settings.force.threshold_n) == (250, 40, 4.5)
    _, _, settings = parse(["--config", str(config), "--force-threshold-n", "6", "--no-early"])
    assert settings.force.threshold_n == 6 and settings.early is False
    config.write_text(json.dumps({"max_age": 250}))
    with pytest.raises(SystemExit):
        parse(["--config", str(config)])


# ---- backends by name -------------------------------------------------------------------
def test_each_hardware_kind_has_its_backends_by_name() -> None:
    assert ARMS.names() == ["sim", "kortex", "ros2"]
    assert CAMERAS.names() == ["sim", "kortex", "none", "realsense"]
    assert HANDS.names() == ["sim", "sdh"]
    with pytest.raises(ValueError, match="no arm backend 'ur5'; known: sim, kortex, ros2"):
        ARMS["ur5"]


def test_one_flag_configures_the_same_device_for_two_sources() -> None:
    parser = argparse.ArgumentParser()
    ARMS.add_arguments(parser, default="sim")
    CAMERAS.add_arguments(parser, default="sim")
    args = parser.parse_args(["--arm", "kortex", "--camera", "kortex", "--kortex-ip", "10.0.0.9"])
    arm, camera = ARMS.settings_from("kortex", args), CAMERAS.settings_from("kortex", args)
    assert arm.ip == camera.ip == "10.0.0.9"  # one flag, both sources
    assert (arm.user, arm.password) == (camera.user, camera.password)


def test_backend_settings_refuse_bad_values() -> None:
    with pytest.raises(ValueError, match="ip must not be empty"):
        KortexConfig(ip=" ")
    with pytest.raises(ValueError, match="baud rate must be positive"):
        SdhConfig(baudrate=0)


def test_a_registry_checks_a_backend_before_it_builds_it() -> None:
    def missing() -> None:
        raise BackendError("vendor library missing: pip install it")

    registry: Registry[str] = Registry("probe")
    registry.register("fake", "a probe", Inner, lambda settings, _context: f"gain {settings.gain}")
    registry.register("vendor", "needs a library", Inner, lambda *_: "never", missing)
    assert registry.create("fake", Inner(gain=3.0), None) == "gain 3.0"
    with pytest.raises(TypeError, match="takes Inner settings"):
        registry.create("fake", Outer(), None)
    with pytest.raises(BackendError, match="pip install"):
        registry.check("vendor")
    with pytest.raises(ValueError, match="registered already"):
        registry.register("fake", "again", Inner, lambda *_: "")


def test_the_kortex_arm_without_its_library_fails_before_any_connection(spawn) -> None:
    proc = spawn("robot_bridge", "--arm", "kortex", "--camera", "sim")
    assert proc.popen.wait(30) == 2
    assert "kortex_api" in proc.output() and "pip install" in proc.output()


def test_the_sdh_hand_named_by_its_new_flags_fails_clearly_without_a_hand(router, spawn) -> None:
    proc = spawn("gripper", "--connect", router, "--hand", "sdh", "--sdh-port", "/dev/no-sdh")
    assert proc.popen.wait(30) == 2
    assert "cannot open the SDH's link: cannot open /dev/no-sdh" in proc.output()


# ---- the policy table -------------------------------------------------------------------
def test_every_policy_has_one_row_whose_needs_cover_what_it_weighs() -> None:
    producers = {"action": "torque_classifier", "fingertips": "fingertip_detector"}
    assert set(POLICY_TABLE) == set(POLICIES)
    for policy, row in POLICY_TABLE.items():
        assert row.needs >= BASE_SERVICES, policy
        assert {producers[m] for m in row.weighs if m in producers} <= row.needs, policy
        assert all(MODALITIES[m].topic in row.topics for m in row.weighs)
    assert POLICY_TABLE[Policy.FUSION].weighs == ("action", "fingertips")
    assert POLICY_TABLE[Policy.FORCE].topics == {"joint_states", "gripper/state"}


# ---- rolling figures --------------------------------------------------------------------
def test_rolling_stats_keep_the_newest_values_and_give_nearest_rank_percentiles() -> None:
    stats = RollingStats(capacity=100)
    assert stats.percentile(0.99) is None
    for value in range(1000):
        stats.add(float(value))
    assert len(stats) == 100
    assert stats.percentile(0.0) == 900.0 and stats.percentile(0.5) == 950.0
    assert stats.percentile(0.99) == 999.0 and stats.percentile(1.0) == 999.0
    with pytest.raises(ValueError):
        stats.percentile(1.5)
