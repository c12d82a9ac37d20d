"""The payloads of PROTOCOL.md as typed msgspec structs.

Every message is a MessagePack map carrying ``schema`` (``handover.<Name>/<version>``),
``stamp_ns``, ``seq`` and ``robot``. Decoding checks the schema tag, required fields, types,
vector lengths, matrix shapes and finite numbers, and raises :class:`SchemaError` naming the
reason. Unknown extra fields are accepted, as PROTOCOL.md allows publishers to add fields.

``python -m common.schemas --write schemas/`` regenerates the committed JSON Schema files;
``--check schemas/`` fails when they have drifted from these definitions.
"""

import argparse
import json
import math
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar

import msgspec

from common.vocabulary import Action, Grasp

ROBOT_ID_PATTERN = "^[a-z0-9_-]+$"
JOINT_NAMES = tuple(f"joint_{i}" for i in range(1, 8))
TACTILE_SHAPE = (6, 13, 6)
TACTILE_MAX = 4095

NonNegInt = Annotated[int, msgspec.Meta(ge=0)]
PositiveInt = Annotated[int, msgspec.Meta(gt=0)]
Vector7 = Annotated[list[float], msgspec.Meta(min_length=7, max_length=7)]
Vector3 = Annotated[list[float], msgspec.Meta(min_length=3, max_length=3)]
Box = Annotated[list[float], msgspec.Meta(min_length=6, max_length=6)]
RobotId = Annotated[str, msgspec.Meta(pattern=ROBOT_ID_PATTERN, max_length=64)]


class SchemaError(ValueError):
    """A payload that is not a valid message; ``category`` groups reasons for counting."""

    def __init__(self, reason: str, category: str = "invalid") -> None:
        super().__init__(reason)
        self.reason = reason
        self.category = category


def _check_finite(field: str, values: Iterable[float]) -> None:
    if not all(map(math.isfinite, values)):
        raise ValueError(f"`{field}` holds a non-finite number")


def _check_rows_finite(field: str, rows: Iterable[Iterable[float]]) -> None:
    for row in rows:
        _check_finite(field, row)


class Message(msgspec.Struct, tag_field="schema", kw_only=True):
    """Fields every payload has (PROTOCOL.md)."""

    stamp_ns: NonNegInt
    seq: NonNegInt
    robot: RobotId


class JointState(Message, tag="handover.JointState/1"):
    name: Annotated[list[str], msgspec.Meta(min_length=7, max_length=7)]
    position: Vector7
    velocity: Vector7
    effort: Vector7

    def __post_init__(self) -> None:
        if tuple(self.name) != JOINT_NAMES:
            raise ValueError("`name` must be joint_1 … joint_7 in order")
        _check_finite("position", self.position)
        _check_finite("velocity", self.velocity)
        _check_finite("effort", self.effort)


class CompressedImage(Message, tag="handover.CompressedImage/1"):
    format: Literal["jpeg", "png"]
    width: PositiveInt
    height: PositiveInt
    data: Annotated[bytes, msgspec.Meta(min_length=1)]


class DepthImage(Message, tag="handover.DepthImage/1"):
    width: PositiveInt
    height: PositiveInt
    encoding: Literal["16UC1"]
    data: bytes

    def __post_init__(self) -> None:
        if len(self.data) != 2 * self.width * self.height:
            raise ValueError(
                f"`data` holds {len(self.data)} bytes, 16UC1 {self.width}×{self.height} needs "
                f"{2 * self.width * self.height}"
            )


class CameraInfo(Message, tag="handover.CameraInfo/1"):
    width: PositiveInt
    height: PositiveInt
    fx: Annotated[float, msgspec.Meta(gt=0)]
    fy: Annotated[float, msgspec.Meta(gt=0)]
    cx: float
    cy: float
    depth_scale: Annotated[float, msgspec.Meta(gt=0)]
    frame: str

    def __post_init__(self) -> None:
        _check_finite("intrinsics", (self.fx, self.fy, self.cx, self.cy, self.depth_scale))


class Tactile(Message, tag="handover.Tactile/1"):
    pads: list[list[list[int]]]

    def __post_init__(self) -> None:
        pads, rows, cols = TACTILE_SHAPE
        if len(self.pads) != pads or any(len(p) != rows for p in self.pads):
            raise ValueError(f"`pads` must be {pads} × {rows} × {cols}")
        for pad in self.pads:
            for row in pad:
                if len(row) != cols:
                    raise ValueError(f"`pads` must be {pads} × {rows} × {cols}")
                if min(row) < 0 or max(row) > TACTILE_MAX:
                    raise ValueError(f"`pads` values must lie in 0…{TACTILE_MAX}")


class GripperState(Message, tag="handover.GripperState/1"):
    joints: Vector7
    grasp: Grasp
    holding: bool
    # Beyond PROTOCOL.md's minimum (a publisher may add fields): what the hand holds, a name
    # from common/objects.py's catalogue. Absent, the object is LAB.md's bottle.
    object: Annotated[str, msgspec.Meta(min_length=1, max_length=64)] = "bottle"

    def __post_init__(self) -> None:
        _check_finite("joints", self.joints)


class GripperCommand(Message, tag="handover.GripperCommand/1"):
    command: Literal["grasp_power", "grasp_pinch", "release", "open", "hold"]
    decision_seq: Annotated[int, msgspec.Meta(ge=-1)]
    issuer: Annotated[str, msgspec.Meta(min_length=1, max_length=128)]


class TorqueWindow(Message, tag="handover.TorqueWindow/1"):
    onset_ns: NonNegInt
    rate_hz: Annotated[float, msgspec.Meta(gt=0, le=100_000)]
    joints: Annotated[list[str], msgspec.Meta(min_length=7, max_length=7)]
    effort: Annotated[list[list[float]], msgspec.Meta(min_length=7, max_length=7)]
    complete: bool

    def __post_init__(self) -> None:
        if tuple(self.joints) != JOINT_NAMES:
            raise ValueError("`joints` must be joint_1 … joint_7 in order")
        samples = {len(row) for row in self.effort}
        if len(samples) != 1 or 0 in samples:
            raise ValueError("`effort` must be 7 × N with N ≥ 1 samples in every row")
        _check_rows_finite("effort", self.effort)


class Wrench(Message, tag="handover.Wrench/1"):
    """The receiver's wrench at the held object: force (N) and moment (N·m) about the
    object's centre, base-frame axes (LAB.md §1), without the object's and the hand's weight.
    From a wrist force/torque sensor (``ft_sensor``), or estimated from joint torques."""

    force: Vector3
    torque: Vector3
    source: Literal["ft_sensor", "estimate"]

    def __post_init__(self) -> None:
        _check_finite("force", self.force)
        _check_finite("torque", self.torque)


class ActionEstimate(Message, tag="handover.ActionEstimate/1"):
    onset_ns: NonNegInt
    window_end_ns: NonNegInt
    label: Action
    probs: dict[Action, Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]]
    complete: bool
    model: str
    latency_ms: Annotated[float, msgspec.Meta(ge=0.0)]

    def __post_init__(self) -> None:
        _check_finite("latency_ms", (self.latency_ms,))
        if self.window_end_ns < self.onset_ns:
            raise ValueError("`window_end_ns` lies before `onset_ns`")
        if self.probs and abs(sum(self.probs.values()) - 1.0) > 1e-3:
            raise ValueError("`probs` must sum to 1")


class FingertipDetections(Message, tag="handover.FingertipDetections/1"):
    frame_stamp_ns: NonNegInt
    boxes: list[Box]
    # NaN marks a fingertip without depth (PROTOCOL.md); infinities are never valid.
    points: list[Vector3]
    grasped: bool
    model: str

    def __post_init__(self) -> None:
        _check_rows_finite("boxes", self.boxes)
        if any(math.isinf(v) for point in self.points for v in point):
            raise ValueError("`points` holds an infinite number")
        if len(self.points) != len(self.boxes):
            raise ValueError("`points` must hold one point per box")


class ReleaseDecision(Message, tag="handover.ReleaseDecision/1"):
    release: bool
    policy: Annotated[str, msgspec.Meta(min_length=1, max_length=64)]
    reason: str
    action: Action | None
    grasped: bool | None
    evidence_stamps: dict[str, NonNegInt]
    onset_ns: NonNegInt
    latency_ms: float
    # Beyond PROTOCOL.md's minimum: what set the decision off ("action", "force",
    # "vision", "input"), each evidence's age at the decision on the robot's clock, the
    # force estimate (force policies), the handover's number and the machine's state after.
    trigger: str = ""
    ages_ms: dict[str, float] = msgspec.field(default_factory=dict)
    force_n: Vector3 | None = None
    handover: NonNegInt = 0
    state: str = ""

    def __post_init__(self) -> None:
        _check_finite("latency_ms", (self.latency_ms,))
        _check_finite("ages_ms", tuple(self.ages_ms.values()))
        if self.force_n is not None:
            _check_finite("force_n", self.force_n)


class GroundTruth(Message, tag="handover.GroundTruth/1"):
    subject: str
    action: Action
    phase: Literal["idle", "approach", "acting", "done"]
    onset_ns: NonNegInt | None
    object: Literal["robot", "human", "falling", "dropped"]
    fingertips: list[Vector3]

    def __post_init__(self) -> None:
        _check_rows_finite("fingertips", self.fingertips)


MESSAGE_TYPES: tuple[type[Message], ...] = (
    JointState,
    CompressedImage,
    DepthImage,
    CameraInfo,
    Tactile,
    GripperState,
    GripperCommand,
    TorqueWindow,
    ActionEstimate,
    FingertipDetections,
    ReleaseDecision,
    GroundTruth,
    Wrench,
)

M = TypeVar("M", bound=Message)


class Header(msgspec.Struct):
    """The common fields alone, decoded without validating the rest (for the recorder)."""

    schema: str
    stamp_ns: NonNegInt
    seq: NonNegInt
    robot: str


def schema_name(message_type: type[Message]) -> str:
    """``handover.JointState/1`` for :class:`JointState`."""
    return message_type.__struct_config__.tag  # type: ignore[return-value]


def zenoh_encoding(message_type: type[Message]) -> str:
    """The Zenoh encoding string PROTOCOL.md gives every sample of this schema."""
    return f"application/msgpack;{schema_name(message_type)}"


BY_SCHEMA: dict[str, type[Message]] = {schema_name(t): t for t in MESSAGE_TYPES}

_encoder = msgspec.msgpack.Encoder()
# A union of tagged structs makes the `schema` tag mandatory; one struct alone would not.
_any_decoder = msgspec.msgpack.Decoder(
    JointState
    | CompressedImage
    | DepthImage
    | CameraInfo
    | Tactile
    | GripperState
    | GripperCommand
    | TorqueWindow
    | ActionEstimate
    | FingertipDetections
    | ReleaseDecision
    | GroundTruth
    | Wrench
)
_header_decoder = msgspec.msgpack.Decoder(Header)


def encode(message: Message) -> bytes:
    return _encoder.encode(message)


def decode(data: bytes | bytearray | memoryview, expected: type[M] | None = None) -> M:
    """Decode and validate one payload; raise :class:`SchemaError` with the reason."""
    try:
        message = _any_decoder.decode(data)
    except msgspec.ValidationError as error:
        text = str(error)
        if "$.schema" in text or "missing required field `schema`" in text:
            raise SchemaError(f"unknown or missing schema: {text}", "schema") from None
        if text.startswith("Expected `object`") and " - at `$" not in text:
            raise SchemaError(f"not a MessagePack map: {text}", "undecodable") from None
        if "non-finite" in text:
            raise SchemaError(text, "non-finite") from None
        raise SchemaError(text, "invalid") from None
    except msgspec.DecodeError as error:
        raise SchemaError(f"not MessagePack: {error}", "undecodable") from None
    except RecursionError:  # maps nested deeper than the interpreter recurses
        raise SchemaError("nested too deeply to decode", "undecodable") from None
    if expected is not None and not isinstance(message, expected):
        raise SchemaError(
            f"expected {schema_name(expected)}, got {schema_name(type(message))}", "schema"
        )
    return message


def decode_header(data: bytes | bytearray | memoryview) -> Header:
    """The common fields of a payload, for code that stores payloads without using them."""
    try:
        return _header_decoder.decode(data)
    except (msgspec.ValidationError, msgspec.DecodeError) as error:
        raise SchemaError(f"no valid message header: {error}", "undecodable") from None
    except RecursionError:
        raise SchemaError("nested too deeply to decode", "undecodable") from None


def _inline_enums(node: Any) -> Any:
    """Each ``$ref`` to a vocabulary written out as its values (sorted, as msgspec does).

    A message's schema file stands alone: a reader needs no shared definitions to check it.
    """
    if isinstance(node, list):
        return [_inline_enums(item) for item in node]
    if not isinstance(node, dict):
        return node
    reference = node.get("$ref", "")
    name = reference.removeprefix("#/$defs/")
    if name in VOCABULARIES and len(node) == 1:
        return {"enum": sorted(member.value for member in VOCABULARIES[name])}
    return {key: _inline_enums(value) for key, value in node.items()}


VOCABULARIES: dict[str, type[Action] | type[Grasp]] = {"Action": Action, "Grasp": Grasp}


def json_schemas() -> dict[str, dict[str, Any]]:
    """One JSON Schema per message, keyed by file name (``JointState.schema.json``)."""
    out: dict[str, dict[str, Any]] = {}
    for message_type in MESSAGE_TYPES:
        schema = msgspec.json.schema(message_type)
        name = message_type.__name__
        body = _inline_enums(schema["$defs"][name])
        body = {
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "$id": f"urn:handover:schema:{name}",
            "title": schema_name(message_type),
            "description": (
                f"{name} payload, MessagePack-encoded on Zenoh with encoding "
                f"'{zenoh_encoding(message_type)}'. `bytes` fields are MessagePack bin "
                "(base64 strings only in JSON renderings)."
            ),
            **{k: v for k, v in body.items() if k != "title"},
        }
        out[f"{name}.schema.json"] = body
    return out


def _render(schema: dict[str, Any]) -> str:
    return json.dumps(schema, indent=2, sort_keys=True, ensure_ascii=False) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m common.schemas", description=__doc__)
    action = parser.add_mutually_exclusive_group(required=True)
    action.add_argument("--write", metavar="DIR", type=Path, help="write the JSON Schemas")
    action.add_argument("--check", metavar="DIR", type=Path, help="fail if DIR has drifted")
    args = parser.parse_args(argv)
    rendered = {name: _render(body) for name, body in json_schemas().items()}
    if args.write:
        args.write.mkdir(parents=True, exist_ok=True)
        for name, text in rendered.items():
            (args.write / name).write_text(text, encoding="utf-8")
        print(f"wrote {len(rendered)} schemas to {args.write}")
        return 0
    drifted = [
        name
        for name, text in rendered.items()
        if not (args.check / name).is_file()
        or (args.check / name).read_text(encoding="utf-8") != text
    ]
    extra = sorted(p.name for p in args.check.glob("*.schema.json") if p.name not in rendered)
    if drifted or extra:
        print(
            f"JSON Schemas in {args.check} drifted from common/schemas.py: {drifted + extra}; "
            "run `python -m common.schemas --write schemas`",
            file=sys.stderr,
        )
        return 1
    print(f"{len(rendered)} JSON Schemas match common/schemas.py")
    return 0


if __name__ == "__main__":
    sys.exit(main())
