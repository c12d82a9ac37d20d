"""Arm sources: where the joint feedback comes from, picked by name (``--arm``).

An :class:`ArmSource` calls ``on_feedback(stamp_ns, actuators)`` for each feedback sample
(each actuator has ``position``, ``velocity`` and ``torque``, Kortex's BaseCyclic names,
mapped by :mod:`.feedback`) and ``on_bad(source, reason)`` for what it could not read.
Backends: ``sim`` (the simulated lab's ``simhw/{robot}/arm/feedback``), ``kortex`` (a
real Gen3's BaseCyclic feedback over UDP 10001 through Kinova's ``kortex_api``) and ``ros2``
(any ROS 2 arm's JointState over rmw_zenoh, :mod:`.ros2`).
"""

import importlib.util
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import msgpack
import zenoh

from common.flags import setting
from common.registry import BackendError, NoSettings, Registry
from services.robot_bridge.ros2 import Ros2Arm, Ros2Config, WrenchHandler

FeedbackHandler = Callable[[int, list[Any]], None]
BadHandler = Callable[[str, str], None]
log = logging.getLogger("handover.robot_bridge")

KORTEX_INSTALL = (
    "the kortex backend needs Kinova's kortex_api, which is not on PyPI: download "
    "kortex_api-2.6.0.post3-py3-none-any.whl from Kinova's Kortex releases "
    "(github.com/Kinovarobotics/kortex, 'Download links'), then "
    "`.venv/bin/pip install kortex_api-2.6.0.post3-py3-none-any.whl protobuf==3.20.3`"
)


class ArmSource(Protocol):
    """What the bridge needs of a source of arm feedback."""

    def start(self, on_feedback: FeedbackHandler, on_bad: BadHandler) -> None: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class SourceContext:
    """What a source may use of the bridge: its session, its robot, its joint-state rate."""

    session: zenoh.Session
    robot: str
    rate_hz: float


@runtime_checkable
class WrenchSource(Protocol):
    """An arm source that may also read a wrist F/T sensor (``has_wrench`` when it does)."""

    @property
    def has_wrench(self) -> bool: ...

    def start_wrench(self, on_wrench: WrenchHandler, on_bad: BadHandler) -> None: ...


# ---- sim ------------------------------------------------------------------------------------
class SimArm:
    """The simulated lab's arm (``simhw/{robot}/arm/feedback``, see sim/hardware.py)."""

    def __init__(self, session: zenoh.Session, robot: str) -> None:
        self.session, self.key = session, f"simhw/{robot}/arm/feedback"
        self._subscriber: Any = None

    def start(self, on_feedback: FeedbackHandler, on_bad: BadHandler) -> None:
        def feedback(sample: zenoh.Sample) -> None:
            try:
                body = msgpack.unpackb(sample.payload.to_bytes())
                on_feedback(int(body["stamp_ns"]), list(body["actuators"]))
            except (ValueError, KeyError, TypeError, msgpack.UnpackException) as error:
                on_bad(str(sample.key_expr), f"feedback: {error!r}")

        self._subscriber = self.session.declare_subscriber(self.key, feedback)

    def close(self) -> None:
        if self._subscriber is not None:
            self._subscriber.undeclare()


# ---- kortex ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class KortexConfig:
    """A Gen3's address and login (shared by the kortex arm and the kortex camera)."""

    ip: str = setting("192.168.1.10", "the Gen3's address", env="KORTEX_IP")
    user: str = setting("admin", "the Kortex login", env="KORTEX_USER")
    password: str = setting("admin", "the Kortex password", env="KORTEX_PASSWORD")

    def __post_init__(self) -> None:
        if not self.ip.strip():
            raise ValueError("the kortex ip must not be empty")
        if not self.user:
            raise ValueError("the kortex user must not be empty")


def prepare_kortex_import() -> None:
    """kortex_api 2.6 (on protobuf 3.20) uses ``collections.MutableMapping`` and
    ``MutableSequence``, which Python 3.10 removed: Kinova's examples put the aliases back
    before importing it, and so does this."""
    import collections
    import collections.abc

    for name in ("MutableMapping", "MutableSequence"):
        if not hasattr(collections, name):
            setattr(collections, name, getattr(collections.abc, name))


def check_kortex_available() -> None:
    """Fail early, before any connection, when kortex_api is missing."""
    if importlib.util.find_spec("kortex_api") is None:
        raise BackendError(KORTEX_INSTALL)


class KortexSession:
    """A logged-in Kortex session over TCP 10000 (configuration) or UDP 10001 (cyclic)."""

    def __init__(self, config: KortexConfig, port: int) -> None:
        prepare_kortex_import()
        try:
            from kortex_api.autogen.messages import Session_pb2
            from kortex_api.RouterClient import RouterClient
            from kortex_api.SessionManager import SessionManager
            from kortex_api.TCPTransport import TCPTransport
            from kortex_api.UDPTransport import UDPTransport
        except ImportError as error:
            raise BackendError(KORTEX_INSTALL) from error
        self.transport = (UDPTransport if port == 10001 else TCPTransport)()
        self.transport.connect(config.ip, port)
        self.router = RouterClient(self.transport, lambda error: log.error("kortex: %s", error))
        info = Session_pb2.CreateSessionInfo()
        info.username, info.password = config.user, config.password
        info.session_inactivity_timeout = 60_000
        info.connection_inactivity_timeout = 2_000
        self.manager = SessionManager(self.router)
        self.manager.CreateSession(info)

    def close(self) -> None:
        self.manager.CloseSession()
        self.transport.disconnect()


class KortexArm:
    """A real Gen3's BaseCyclic feedback, polled at the bridge's rate (at least 100 Hz)."""

    def __init__(self, config: KortexConfig, rate_hz: float) -> None:
        prepare_kortex_import()
        try:
            from kortex_api.autogen.client_stubs.BaseCyclicClientRpc import BaseCyclicClient
        except ImportError as error:
            raise BackendError(KORTEX_INSTALL) from error
        self.rate_hz = rate_hz
        self._session = KortexSession(config, 10001)
        self._cyclic = BaseCyclicClient(self._session.router)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self, on_feedback: FeedbackHandler, on_bad: BadHandler) -> None:
        def poll() -> None:
            period = 1.0 / self.rate_hz
            next_due = time.monotonic()
            while not self._stop.is_set():
                try:
                    # Feedback carries no time: the midpoint of the request and its reply,
                    # the round trip measured on each call, stands for its sampling.
                    asked = time.time_ns()
                    feedback = self._cyclic.RefreshFeedback()
                    on_feedback((asked + time.time_ns()) // 2, list(feedback.actuators))
                except Exception as error:  # the arm's link: report, keep polling
                    on_bad("kortex/feedback", repr(error))
                next_due += period
                self._stop.wait(max(0.0, next_due - time.monotonic()))

        self._thread = threading.Thread(target=poll, name="kortex-feedback", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
        self._session.close()


ARMS: Registry[ArmSource] = Registry("arm")
ARMS.register(
    "sim",
    "the simulated lab (handover world)",
    NoSettings,
    lambda _config, context: SimArm(context.session, context.robot),
)
ARMS.register(
    "kortex",
    "a Kinova Gen3 through kortex_api (BaseCyclic, UDP 10001)",
    KortexConfig,
    lambda config, context: KortexArm(config, max(context.rate_hz, 100.0)),
    check_kortex_available,
)
ARMS.register(
    "ros2",
    "any ROS 2 arm: sensor_msgs/JointState from rmw_zenoh's keys (rosbags' CDR)",
    Ros2Config,
    lambda config, context: Ros2Arm(config, context.session),
)
