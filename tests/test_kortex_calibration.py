"""The Gen3 vision module's calibration as the bridge reads it through Kortex.

kortex_api is not on PyPI, so no test here talks to it: these run ``vision_calibration``
against stand-ins that answer as Kinova's examples (500-Gen3_vision_configuration) show
the calls: the vision module's device id from ``ReadAllDevices``, then
``GetIntrinsicParameters(SensorIdentifier, device_id)`` for each sensor (its size as the
2.x ``resolution`` enum) and ``GetExtrinsicParameters(device_id)``. They check the calls'
arguments and the mapping, not the API itself.
"""

from types import SimpleNamespace

import numpy as np
import pytest

from common.registry import BackendError
from services.robot_bridge.cameras import vision_calibration
from services.robot_bridge.registration import Pinhole

VISION, ACTUATOR = 13, 7  # device types; only their difference matters here
SENSOR_COLOR, SENSOR_DEPTH = 1, 2
RESOLUTIONS = {  # VisionConfig.Resolution as Kortex 2.x numbers it
    0: "RESOLUTION_UNSPECIFIED", 1: "RESOLUTION_320x240", 2: "RESOLUTION_424x240",
    3: "RESOLUTION_480x270", 4: "RESOLUTION_640x480", 5: "RESOLUTION_1280x720",
    6: "RESOLUTION_1920x1080",
}  # fmt: skip


class _Resolution:
    @staticmethod
    def Name(value: int) -> str:  # noqa: N802 (protobuf's enum wrapper's name)
        return RESOLUTIONS[value]


PB2 = SimpleNamespace(
    Resolution=_Resolution,
    SensorIdentifier=lambda: SimpleNamespace(sensor=0),
    SENSOR_COLOR=SENSOR_COLOR,
    SENSOR_DEPTH=SENSOR_DEPTH,
)


def _row(*values: float) -> SimpleNamespace:
    return SimpleNamespace(column1=values[0], column2=values[1], column3=values[2])


class _Devices:
    def ReadAllDevices(self) -> SimpleNamespace:  # noqa: N802 (Kortex's method names)
        return SimpleNamespace(
            device_handle=[
                SimpleNamespace(device_type=ACTUATOR, device_identifier=1),
                SimpleNamespace(device_type=VISION, device_identifier=14),
            ]
        )


class _Vision:
    def __init__(self, resolution: dict[int, int]) -> None:
        self.resolution = resolution
        self.calls: list[tuple] = []

    def GetIntrinsicParameters(self, sensor, device_id: int) -> SimpleNamespace:  # noqa: N802
        self.calls.append(("intrinsics", sensor.sensor, device_id))
        colour = sensor.sensor == SENSOR_COLOR
        return SimpleNamespace(
            sensor=sensor.sensor,
            resolution=self.resolution[sensor.sensor],
            focal_length_x=1297.67 if colour else 360.013,
            focal_length_y=1298.63 if colour else 360.013,
            principal_point_x=620.91 if colour else 243.872,
            principal_point_y=238.28 if colour else 137.922,
        )

    def GetExtrinsicParameters(self, device_id: int) -> SimpleNamespace:  # noqa: N802
        self.calls.append(("extrinsics", device_id))
        return SimpleNamespace(
            rotation=SimpleNamespace(
                row1=_row(1.0, 0.001, 0.0), row2=_row(-0.001, 1.0, 0.0), row3=_row(0.0, 0.0, 1.0)
            ),
            translation=SimpleNamespace(t_x=-0.0195, t_y=-0.005, t_z=0.0001),
        )


def test_the_calibration_is_read_from_the_vision_module_by_its_device_id() -> None:
    vision = _Vision({SENSOR_COLOR: 5, SENSOR_DEPTH: 3})
    color, depth, rotation, translation = vision_calibration(_Devices(), vision, PB2, VISION)
    assert vision.calls == [
        ("intrinsics", SENSOR_COLOR, 14), ("intrinsics", SENSOR_DEPTH, 14), ("extrinsics", 14)
    ]  # fmt: skip
    assert color == Pinhole(1280, 720, 1297.67, 1298.63, 620.91, 238.28)
    assert depth == Pinhole(480, 270, 360.013, 360.013, 243.872, 137.922)
    assert rotation == pytest.approx(np.array([[1, 0.001, 0], [-0.001, 1, 0], [0, 0, 1]]))
    assert translation == pytest.approx([-0.0195, -0.005, 0.0001])


def test_an_older_message_with_width_and_height_is_read_too() -> None:
    class _OldVision(_Vision):
        def GetIntrinsicParameters(self, sensor, device_id):  # noqa: N802
            found = super().GetIntrinsicParameters(sensor, device_id)
            found.width, found.height = (640, 480) if sensor.sensor == SENSOR_COLOR else (424, 240)
            return found

    color, depth, _, _ = vision_calibration(
        _Devices(), _OldVision({SENSOR_COLOR: 0, SENSOR_DEPTH: 0}), PB2, VISION
    )
    assert (color.width, color.height, depth.width, depth.height) == (640, 480, 424, 240)


def test_an_arm_without_a_vision_module_or_a_resolution_is_an_error() -> None:
    class _NoVision(_Devices):
        def ReadAllDevices(self):  # noqa: N802
            return SimpleNamespace(device_handle=[SimpleNamespace(device_type=ACTUATOR)])

    with pytest.raises(BackendError, match="no vision module"):
        vision_calibration(_NoVision(), _Vision({}), PB2, VISION)
    with pytest.raises(BackendError, match="no resolution"):
        vision_calibration(_Devices(), _Vision({SENSOR_COLOR: 0, SENSOR_DEPTH: 3}), PB2, VISION)


def test_kortex_apis_old_collections_aliases_are_put_back_before_it_is_imported() -> None:
    """kortex_api 2.6 needs collections.MutableMapping and MutableSequence (gone since
    Python 3.10), as Kinova's examples restore them."""
    import collections
    import collections.abc

    from services.robot_bridge.arms import prepare_kortex_import

    prepare_kortex_import()
    assert collections.MutableMapping is collections.abc.MutableMapping  # type: ignore[attr-defined]
    assert collections.MutableSequence is collections.abc.MutableSequence  # type: ignore[attr-defined]
