import json
import math
from pathlib import Path

import jsonschema
import msgpack
import pytest

from common import schemas
from tests.examples import examples

SCHEMA_DIR = Path(__file__).resolve().parent.parent / "schemas"


def _mutated(message: schemas.Message, **changes: object) -> bytes:
    body = msgpack.unpackb(schemas.encode(message))
    body.update(changes)
    return msgpack.packb(body, use_bin_type=True)


@pytest.mark.parametrize("message", examples(), ids=lambda m: type(m).__name__)
def test_round_trip(message: schemas.Message) -> None:
    payload = schemas.encode(message)
    decoded = schemas.decode(payload, type(message))
    assert type(decoded) is type(message)
    assert schemas.encode(decoded) == payload  # byte-exact, NaN included
    assert msgpack.unpackb(payload)["schema"] == schemas.schema_name(type(message))


def test_every_schema_has_an_example() -> None:
    assert {type(m) for m in examples()} == set(schemas.MESSAGE_TYPES)


def test_extra_fields_are_accepted() -> None:
    message = examples()[0]
    assert schemas.decode(_mutated(message, future_field=[1, 2]), schemas.JointState)


@pytest.mark.parametrize(
    ("changes", "category", "needle"),
    [
        ({"schema": "handover.JointState/2"}, "schema", "JointState/2"),
        ({"schema": "other.Thing/1"}, "schema", "other.Thing/1"),
        ({"position": [0.0] * 6}, "invalid", "length"),
        ({"position": [0.0] * 6 + ["x"]}, "invalid", "float"),
        ({"effort": [math.nan] + [0.0] * 6}, "invalid", "non-finite"),
        ({"velocity": [math.inf] + [0.0] * 6}, "invalid", "non-finite"),
        ({"name": ["a"] * 7}, "invalid", "joint_1"),
        ({"stamp_ns": -5}, "invalid", "stamp_ns"),
        ({"robot": "Gen 3"}, "invalid", "robot"),
    ],
)
def test_joint_state_refusals(changes: dict, category: str, needle: str) -> None:
    with pytest.raises(schemas.SchemaError) as caught:
        schemas.decode(_mutated(examples()[0], **changes), schemas.JointState)
    assert caught.value.category in (category, "non-finite")
    assert needle in str(caught.value)


def test_missing_schema_and_missing_field() -> None:
    body = msgpack.unpackb(schemas.encode(examples()[0]))
    del body["schema"]
    with pytest.raises(schemas.SchemaError, match="schema"):
        schemas.decode(msgpack.packb(body))
    body = msgpack.unpackb(schemas.encode(examples()[0]))
    del body["effort"]
    with pytest.raises(schemas.SchemaError, match="effort"):
        schemas.decode(msgpack.packb(body))


def test_wrong_schema_for_the_key() -> None:
    tactile = schemas.encode(examples()[4])
    with pytest.raises(schemas.SchemaError, match=r"expected handover\.JointState/1"):
        schemas.decode(tactile, schemas.JointState)


@pytest.mark.parametrize(
    "payload", [b"", b"\xc1", b"\x93\x01\x02\x03", b"not msgpack at all", bytes(range(256))]
)
def test_garbage_is_refused(payload: bytes) -> None:
    with pytest.raises(schemas.SchemaError):
        schemas.decode(payload)


def test_shapes_and_payload_sizes() -> None:
    window = examples()[7]
    with pytest.raises(schemas.SchemaError, match="7 × N"):
        schemas.decode(_mutated(window, effort=[[0.0] * 40] * 6 + [[0.0] * 39]))
    with pytest.raises(schemas.SchemaError, match="length"):
        schemas.decode(_mutated(window, effort=[[0.0] * 40] * 8))
    depth = examples()[2]
    with pytest.raises(schemas.SchemaError, match="16UC1"):
        schemas.decode(_mutated(depth, data=bytes(15)))
    tactile = examples()[4]
    pads = [[[0] * 6 for _ in range(13)] for _ in range(6)]
    pads[2][3][4] = 4096
    with pytest.raises(schemas.SchemaError, match="4095"):
        schemas.decode(_mutated(tactile, pads=pads))
    with pytest.raises(schemas.SchemaError, match="× 13 ×"):
        schemas.decode(_mutated(tactile, pads=pads[:5]))


def test_fingertip_points_allow_nan_but_not_inf() -> None:
    detections = examples()[9]
    assert math.isnan(schemas.decode(schemas.encode(detections)).points[1][0])
    with pytest.raises(schemas.SchemaError, match="infinite"):
        schemas.decode(_mutated(detections, points=[[0, 0, math.inf], [0, 0, 1]]))
    with pytest.raises(schemas.SchemaError, match="one point per box"):
        schemas.decode(_mutated(detections, points=[[0, 0, 1]]))


def test_action_probabilities_and_labels() -> None:
    estimate = examples()[8]
    with pytest.raises(schemas.SchemaError):
        schemas.decode(_mutated(estimate, label="wave"))
    with pytest.raises(schemas.SchemaError, match="sum to 1"):
        schemas.decode(_mutated(estimate, probs={"pull": 0.5}))


def test_header_decoding_skips_the_body() -> None:
    header = schemas.decode_header(schemas.encode(examples()[1]))
    assert (header.schema, header.seq, header.robot) == ("handover.CompressedImage/1", 3, "gen3")


def test_committed_json_schemas_match_definitions() -> None:
    assert schemas.main(["--check", str(SCHEMA_DIR)]) == 0


@pytest.mark.parametrize("message", examples(), ids=lambda m: type(m).__name__)
def test_examples_validate_against_committed_json_schema(message: schemas.Message) -> None:
    """A client in another language validates with the JSON Schema files alone."""
    name = type(message).__name__
    schema = json.loads((SCHEMA_DIR / f"{name}.schema.json").read_text())
    body = msgpack.unpackb(schemas.encode(message))
    body = {k: ("<bin>" if isinstance(v, bytes) else v) for k, v in body.items()}
    if name == "FingertipDetections":
        body["points"] = [[0.0 if math.isnan(v) else v for v in p] for p in body["points"]]
    jsonschema.validate(body, schema)
    broken = dict(body)
    broken.pop("stamp_ns")
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(broken, schema)
