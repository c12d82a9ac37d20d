"""The base every handover process builds on.

A :class:`Service` owns one Zenoh session and, for each robot it serves, declares the
liveliness token ``handover/{robot}/alive/{service}`` and answers JSON status queries on
``handover/{robot}/status/{service}`` (PROTOCOL.md). Typed subscriptions decode and validate
every payload; anything malformed, of the wrong schema, oversized, or stamped before the
previous sample of its key is counted in ``rejected``, logged once per key and reason, and
dropped, so bad input can never reach a service's logic. A sample on the previous one's
stamp is no refusal (PROTOCOL.md refuses stamps that go back); :class:`StampRule` says whether
it is used, and one that is not is counted in ``repeated``. SIGTERM and SIGINT stop the
service cleanly (the session is closed, tokens vanish) well inside 2 s.
"""

import functools
import gc
import json
import logging
import os
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, TypeVar

import zenoh

from common import __version__, keys, schemas
from common.counters import Counters, Seen, StampGuard, StampRule
from common.drain import SampleDrain
from common.process import install_stop_signals, wait_for_stop
from common.publisher import TopicPublisher
from common.session import ZenohSettings, close_session, exit_unless_closed, open_session

VERSION = __version__
# A payload above this is refused before decoding (a 16UC1 4K depth frame is 16.6 MB).
MAX_IMAGE_PAYLOAD = 32 * 1024 * 1024
MAX_PAYLOAD = 1024 * 1024
_IMAGE_SCHEMAS = (schemas.CompressedImage, schemas.DepthImage)
# Rejections of one (key, reason) are logged on the first occurrence and then every Nth.
LOG_EVERY_NTH_REJECTION = 1000
# How long a busy thread keeps the GIL from another that waits for it (Python's default:
# 5 ms). One subscription per topic keeps its thread busy under load, and each hop of a
# decision (a window classified, an estimate taken in) waited up to that long for it.
GIL_SWITCH_S = 0.0005

M = TypeVar("M", bound=schemas.Message)
D = TypeVar("D")
Handler = Callable[[str, Any], None]


class Service:
    """One handover process: a session, liveliness, status, typed input and output."""

    def __init__(
        self,
        name: str,
        robots: Sequence[str],
        settings: ZenohSettings,
        log: logging.Logger | None = None,
    ) -> None:
        self.name = keys.validate_service_name(name)
        self.robots = [keys.validate_robot_id(robot) for robot in robots]
        self.settings = settings
        self.log = log or logging.getLogger(f"handover.{name}")
        self.counters = Counters()
        self.stamps = StampGuard()
        self.stop_event = threading.Event()
        self.started_monotonic = time.monotonic()
        self.session: zenoh.Session
        # A service that takes topics of several robots takes them on a session of its own
        # (subscribe_topic): Zenoh's cost of routing each received sample grows with every
        # declaration in the session, and one per robot of tokens, status queryables and
        # publishers (about 1000 in fusion at 200 robots) made its receiving threads five
        # times as busy as the samples alone.
        self.data_session: zenoh.Session
        self._declared: list[Any] = []  # what close() undeclares: see declare()
        self._publishers: list[TopicPublisher] = []
        self.inputs: list[str] = []  # the key expressions subscribed, shown in the status
        self._sample_drain: SampleDrain | None = None  # the topics of several robots: one thread
        self.closed_cleanly = True  # False when Zenoh's close hung at the stop

    # ---- lifecycle -------------------------------------------------------------------------
    def start(self) -> None:
        sys.setswitchinterval(GIL_SWITCH_S)
        self.session = open_session(self.settings, self.stop_event)
        self.data_session = self.session  # until a topic of several robots is subscribed
        for key in self.status_keys():
            self.queryable(key, functools.partial(self._on_status, key=key))
        self.setup()
        # What is alive once set up (the imports, torch and its models: about 175 000
        # objects in the classifier) stays so: frozen, the collector no longer walks it.
        # Walked, a full collection took the classifier about 100 ms and fusion 15-50 ms,
        # a pause in which no sample is taken (docs/measured.md, "Scale, a fifth look").
        gc.freeze()
        if self._sample_drain is not None:
            self._sample_drain.start()
        # Liveliness last: a peer that sees the token can rely on the service being ready.
        for key in self.alive_keys():
            self.declare(self.session.liveliness().declare_token(key))
        self.log.info(
            "%s up, answering %s (%s)",
            self.name,
            ", ".join(self.status_keys()),
            self.settings.describe(),
        )

    def status_keys(self) -> list[str]:
        return [keys.status_key(robot, self.name) for robot in self.robots]

    def alive_keys(self) -> list[str]:
        return [keys.alive_key(robot, self.name) for robot in self.robots]

    def setup(self) -> None:
        """Declare subscriptions and publishers; called once the session is open."""

    def loop(self) -> None:
        """The service's main-thread work; by default, wait for a stop signal."""
        wait_for_stop(self.stop_event)

    def teardown(self) -> None:
        """Release what :meth:`setup` made beyond declarations (threads, devices)."""

    def close(self) -> None:
        self.stop_event.set()
        try:
            self.teardown()
        finally:
            # Subscribers first: a callback still running must not find its publisher gone.
            self.undeclare_all()
            for publisher in self._publishers:
                publisher.undeclare()
            self._publishers.clear()
            self.closed_cleanly = close_session(self.session)
            if self.data_session is not self.session:
                self.closed_cleanly &= close_session(self.data_session)
            self.log.info("%s stopped", self.name)

    def run(self) -> int:
        """Start, work until SIGTERM/SIGINT or :meth:`loop` returns, then close."""
        install_stop_signals(self.stop_event)
        try:
            self.start()
        except BaseException as error:
            # A half-started service must not linger: an open session keeps the process up
            # (the data session's router may be the one that did not answer).
            self.stop_event.set()
            opened = {
                id(s): s for s in (getattr(self, n, None) for n in ("session", "data_session"))
            }
            for session in opened.values():
                if session is not None:
                    session.close()
            if isinstance(error, ConnectionError):
                self.log.error("%s", error)
                return 2
            raise
        try:
            self.loop()
        finally:
            self.close()
        exit_unless_closed(self.closed_cleanly)
        return 0

    # ---- declarations ---------------------------------------------------------------------
    def declare(self, declared: D) -> D:
        """Keep a Zenoh declaration (anything with ``undeclare()``) until :meth:`close`.

        Declarations are undeclared in reverse order, before the publishers, so that a
        callback still running never finds what it publishes on gone.
        """
        self._declared.append(declared)
        return declared

    def undeclare_all(self) -> None:
        """Undeclare every declaration now, newest first (a service that must stop its input
        before its teardown finishes; :meth:`close` does it in any case)."""
        for declared in reversed(self._declared):
            declared.undeclare()
        self._declared.clear()

    def queryable(self, key_expr: str, handler: Callable[[zenoh.Query], None]) -> None:
        """Answer queries on ``key_expr`` with ``handler(query)`` until the service closes."""
        self.declare(self.session.declare_queryable(key_expr, handler))

    def liveliness_subscriber(
        self, key_expr: str, handler: Callable[[zenoh.Sample], None], *, history: bool = True
    ) -> None:
        """Follow liveliness tokens on ``key_expr``: a PUT as one appears, a DELETE as it goes.

        With ``history`` the tokens already alive are delivered first.
        """
        self.declare(
            self.session.liveliness().declare_subscriber(key_expr, handler, history=history)
        )

    def raw_subscriber(self, key_expr: str, handler: Callable[[zenoh.Sample], None]) -> None:
        """Samples on ``key_expr`` as they come, undecoded (for a tool that stores payloads)."""
        self.declare(self.session.declare_subscriber(key_expr, handler))

    # ---- input ------------------------------------------------------------------------------
    def subscribe(
        self,
        key_expr: str,
        handler: Handler,
        expected: type[M] | None = None,
        stamp_rule: StampRule = StampRule.EVENTS,
    ) -> None:
        """Deliver valid messages on ``key_expr`` to ``handler(key, message)``.

        The schema is the key's (PROTOCOL.md's table), or ``expected`` where the key is not
        in the table. Handler exceptions are logged and counted in ``last_error``; they never
        reach Zenoh's threads.
        """

        def on_sample(sample: zenoh.Sample) -> None:
            self._deliver(str(sample.key_expr), sample, handler, expected, stamp_rule)

        self.raw_subscriber(key_expr, on_sample)
        self.inputs.append(key_expr)

    def subscribe_topic(
        self,
        topic: str,
        handlers: Mapping[str, Handler],
        expected: type[M] | None = None,
        stamp_rule: StampRule = StampRule.EVENTS,
        urgent: bool = False,
        first: Callable[[str], bool] | None = None,
    ) -> None:
        """Deliver valid messages on ``handover/{robot}/{topic}``, for each robot of
        ``handlers``, to that robot's ``handler(key, message)``; ``urgent``: a decision
        waits on them, so the drain takes more of them a turn (``SampleDrain``; one robot's
        subscription has no drain and no turns); ``first(robot)``: whether a robot's samples
        go before those of robots it is False for (the drain's ``Backlog``).

        One robot: a subscription on its own key. Several: one on ``handover/*/{topic}``,
        whose samples of robots not served are dropped by their key, before decoding, and
        counted in ``foreign``, and all such topics taken on one thread (``SampleDrain``).
        Zenoh runs each subscription's callbacks on a Python thread of its own: one
        subscription per robot and topic was 150 threads at 50 robots, each woken and
        handed the GIL for every sample, and even one per topic spent more of a core on
        the handing over than on the work at 200 (bench/bench_scale.py measures it).
        """
        if len(handlers) == 1:
            [(robot, handler)] = handlers.items()
            self.subscribe(keys.topic_key(robot, topic), handler, expected, stamp_rule)
            return
        for robot in handlers:
            keys.topic_key(robot, topic)  # the robot ids and the topic are valid
        start = len(keys.ROOT) + 1

        def robot_in(key: str) -> str:
            return key[start : key.find("/", start)]

        def robot_of(sample: zenoh.Sample) -> str:
            return robot_in(str(sample.key_expr))

        def on_sample(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            handler = handlers.get(robot_in(key))
            if handler is None:
                self.counters.count_foreign()
                return
            self._deliver(key, sample, handler, expected, stamp_rule)

        def goes_first(robot: str) -> bool:
            return robot in handlers and first is not None and first(robot)

        key_expr = f"{keys.ROOT}/*/{topic}"
        if self._sample_drain is None:
            self.data_session = open_session(self.settings, self.stop_event)
            self._sample_drain = self.declare(
                SampleDrain(self.data_session, self.name, self.log, self.counters.note_error)
            )
        order = None if first is None else (robot_of, goes_first)
        self._sample_drain.subscribe(key_expr, on_sample, urgent, order)
        self.inputs.append(key_expr)

    def _deliver(
        self,
        key: str,
        sample: zenoh.Sample,
        handler: Handler,
        expected: type[M] | None,
        stamp_rule: StampRule,
    ) -> None:
        message = self.accept(key, sample.payload.to_bytes(), expected, stamp_rule)
        if message is None:
            return
        try:
            handler(key, message)
        except Exception as error:
            self.counters.note_error(f"{key}: handler failed: {error!r}")
            self.log.exception("handler for %s failed", key)

    def accept(
        self,
        key: str,
        payload: bytes,
        expected: type[M] | None = None,
        stamp_rule: StampRule = StampRule.EVENTS,
    ) -> schemas.Message | None:
        """Validate one payload received on ``key``; count and log it if refused."""
        self.counters.count_received()
        schema = keys.schema_for_key(key) or expected
        limit = MAX_IMAGE_PAYLOAD if schema in _IMAGE_SCHEMAS else MAX_PAYLOAD
        if len(payload) > limit:
            self.reject(key, "too-large", f"{len(payload)} bytes exceeds {limit}")
            return None
        try:
            message = schemas.decode(payload, schema)
        except schemas.SchemaError as error:
            self.reject(key, error.category, error.reason)
            return None
        robot = key.split("/")[1] if key.count("/") >= 2 else None
        if robot is not None and message.robot != robot:
            self.reject(key, "robot", f"payload robot {message.robot!r} on a key of {robot!r}")
            return None
        if stamp_rule is StampRule.UNCHECKED:
            return message
        seen = self._stamp_seen(key, message, stamp_rule, False, self.reject)
        return None if seen is None else message

    def take_sample(self, key: str, message: schemas.Message) -> Seen | None:
        """Check one sample of a stream whose publisher may restart (a subscription with
        :attr:`StampRule.UNCHECKED`): None when it is refused (it goes back) or not used (a
        second sample of the last one's instant), else :attr:`Seen.NEW` or
        :attr:`Seen.RESTARTED` (the stream starts afresh)."""
        # Counted as every service counts it, not by a subclass's own reject: its caller may
        # hold a lock that the subclass's reaction takes (fusion's does).
        reject = functools.partial(Service.reject, self)
        return self._stamp_seen(key, message, StampRule.SAMPLES, True, reject)

    def _stamp_seen(
        self,
        key: str,
        message: schemas.Message,
        stamp_rule: StampRule,
        restarts: bool,
        reject: Callable[[str, str, str], None],
    ) -> Seen | None:
        """The sample's stamp judged (StampGuard) and taken by ``stamp_rule``: None when it
        is refused (counted by ``reject``) or not used (counted in ``repeated``)."""
        seen = self.stamps.check(key, message.stamp_ns, message.seq, restarts=restarts)
        if seen is Seen.BACK:
            reject(key, "stamp", self.stamps.why_back(key, message.stamp_ns))
            return None
        if seen is Seen.DUPLICATE or (seen is Seen.SAME and stamp_rule is StampRule.SAMPLES):
            self.counters.count_repeated()
            return None
        return seen

    def reject(self, key: str, category: str, reason: str) -> None:
        seen = self.counters.count_rejected(key, category, f"{key}: {category}: {reason}")
        if seen == 1 or seen % LOG_EVERY_NTH_REJECTION == 0:
            self.log.warning(
                "rejected on %s (%s, %d so far): %s", key, category, seen, reason[:300]
            )

    # ---- output -----------------------------------------------------------------------------
    def publisher(self, robot: str, topic: str) -> TopicPublisher:
        publisher = TopicPublisher(self.session, self.counters, robot, topic)
        self._publishers.append(publisher)
        return publisher

    # ---- status -----------------------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        base = {
            "service": self.name,
            "version": VERSION,
            "robots": self.robots,
            "pid": os.getpid(),
            "inputs": list(self.inputs),
            "uptime_s": round(time.monotonic() - self.started_monotonic, 3),
            **self.counters.snapshot(),
        }
        extra = self.status_extra()
        clash = sorted(set(base) & set(extra))
        if clash:  # tools read the base fields (the fuzz campaign reads `inputs`)
            raise ValueError(f"{self.name}: status_extra may not redefine {clash}")
        return base | extra

    def status_extra(self) -> dict[str, Any]:
        return {}

    def _on_status(self, query: zenoh.Query, key: str) -> None:
        try:
            body = json.dumps(self.status(), default=str)
        except Exception as error:  # status must answer even when a subclass breaks
            body = json.dumps({"service": self.name, "last_error": f"status failed: {error!r}"})
        # Reply on our own key, not the query's (which may be a wildcard).
        query.reply(key, body, encoding=zenoh.Encoding.APPLICATION_JSON)


def query_parameters(query: zenoh.Query) -> dict[str, str]:
    """A query's selector parameters; Zenoh separates them with ``;``, we also accept ``&``."""
    text = str(query.selector.parameters) if query.selector is not None else ""
    out: dict[str, str] = {}
    for part in text.replace("&", ";").split(";"):
        name, _, value = part.partition("=")
        if name:
            out[name.strip()] = value.strip()
    return out
