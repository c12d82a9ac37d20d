import pytest

from common import keys, schemas


def test_every_protocol_topic_has_a_builder_and_parses_back() -> None:
    for topic, message_type in keys.TOPICS.items():
        key = keys.topic_key("gen3", topic)
        assert key == f"handover/gen3/{topic}"
        parsed = keys.parse_key(key)
        assert (parsed.robot, parsed.kind, parsed.name) == ("gen3", "topic", topic)
        assert parsed.schema is message_type
    assert set(keys.TOPICS.values()) == set(schemas.MESSAGE_TYPES)


def test_status_and_alive_keys() -> None:
    assert keys.status_key("arm-2", "fusion") == "handover/arm-2/status/fusion"
    assert keys.alive_key("arm-2", "fusion") == "handover/arm-2/alive/fusion"
    parsed = keys.parse_key("handover/arm-2/alive/fusion")
    assert (parsed.kind, parsed.name, parsed.schema) == ("alive", "fusion", None)


@pytest.mark.parametrize("robot", ["", "Gen3", "gen 3", "a/b", "x" * 65, "recorder", "ünï"])
def test_invalid_robot_ids(robot: str) -> None:
    with pytest.raises(keys.KeySpaceError):
        keys.validate_robot_id(robot)


@pytest.mark.parametrize(
    "key", ["other/gen3/joint_states", "handover/gen3", "handover/gen3/unknown", "handover/G/x"]
)
def test_keys_outside_the_space(key: str) -> None:
    with pytest.raises(keys.KeySpaceError):
        keys.parse_key(key)
    assert keys.schema_for_key(key) is None


def test_with_robot() -> None:
    assert keys.with_robot("handover/gen3/camera/color", "b2") == "handover/b2/camera/color"
