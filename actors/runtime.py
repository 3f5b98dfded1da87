"""The small runtime every actor shares: a Zenoh session, typed pub/sub and queries, liveliness,
logs that also go on the bus, and a clean stop on SIGINT or SIGTERM.

Zenoh calls subscriber and queryable callbacks on its own threads, which must never run Python
for long. A subscription therefore takes its samples into a Zenoh ring buffer, with no Python
callback at all, and one worker thread per subscription drains it, decodes and runs the handler. A
queryable's callback only puts the query in a mailbox that a worker thread answers from. Handlers
of one subscription run in order; handlers of different subscriptions run side by side.

Actor logic takes a ``Bus``: ``Actor`` is one, and tests/fakes.py has an in-memory one.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import queue
import signal
import sys
import threading
import time
import uuid
from collections import Counter
from collections.abc import Callable, Sequence
from importlib import resources
from pathlib import Path
from typing import Any, Protocol, TypeVar

import zenoh
import zenoh.ext

from llmdrone.actors.health import Health
from llmdrone.base.errors import LlmDroneError
from llmdrone.schemas import codec, keys
from llmdrone.schemas import messages as m
from llmdrone.schemas.actors import kind_of

M = TypeVar("M", bound=m.Message)

log = logging.getLogger("llmdrone")

SUPERVISED_ENV = "LLMDRONE_SUPERVISED"
HEARTBEAT_S = 0.5
"""How often a publisher that keeps samples says how far it has got, so that a subscriber notices
a lost sample and asks for it again."""
STARTUP_WAIT_S = 30.0
NOT_SERVING_RETRY_S = 0.2
"""How long a query waits for its server to appear before it is sent."""


class ConfigFileError(LlmDroneError):
    """A Zenoh config file that is missing or that Zenoh refuses."""


class QueryError(LlmDroneError):
    """A query that got no valid answer: nobody answered (UNREACHABLE: ask again once the actor
    is back), or the answer was an error or garbage (REFUSED)."""

    def __init__(self, message: str, failure: m.Failure) -> None:
        super().__init__(message)
        self.failure = failure


class Bus(Protocol):
    """What actor logic needs of the bus."""

    name: str
    site: str

    def publish(self, topic: keys.Topic, msg: m.Message) -> None: ...

    def subscribe(
        self,
        topics: keys.Topic | Sequence[keys.Topic],
        handler: Callable[[Any], None],
        *,
        queue_size: int = 1000,
        history: bool = False,
    ) -> None: ...

    def serve(self, topic: keys.Topic, handler: Callable[[Any], m.Message]) -> None: ...

    def query(self, topic: keys.Topic, request: m.Message, *, timeout_s: float) -> Any: ...

    def log(self, level: str, text: str, **fields: object) -> None: ...

    def alive(self, actor: str) -> bool: ...

    def wait_for(self, actors: Sequence[str], timeout_s: float) -> list[str]: ...


def state_dir(site: str) -> Path:
    """Where actors keep what must outlive them (the planner's journal, the drone's flight
    record): $LLMDRONE_STATE_DIR/<site>, by default ~/.local/state/llmdrone/<site>."""
    root = os.environ.get("LLMDRONE_STATE_DIR") or Path.home() / ".local" / "state" / "llmdrone"
    folder = Path(root) / site
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def deploy_config_path(name: str) -> Path:
    """A config shipped in deploy/, for example ``client-local.json5``."""
    return Path(str(resources.files("llmdrone.deploy").joinpath(name)))


def zenoh_config(
    path: str | Path | None = None,
    *,
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
    mode: str | None = None,
) -> zenoh.Config:
    """Load a Zenoh config file (a client of the local router by default) and override its
    endpoints. A session told to listen is a peer, since a client cannot listen."""
    file = Path(path) if path else deploy_config_path("client-local.json5")
    if not file.is_file():
        raise ConfigFileError(f"cannot read the Zenoh config {file}: no such file")
    try:
        config = zenoh.Config.from_file(str(file))
    except zenoh.ZError as exc:
        raise ConfigFileError(f"the Zenoh config {file} is not valid: {exc}") from None
    mode = mode or ("peer" if listen else None)
    if mode:
        config.insert_json5("mode", json.dumps(mode))
    if connect:
        config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if listen:
        config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    return config


def _survive(work: Callable[[Any], None], item: Any, where: str) -> None:
    """Run a handler; whatever it raises is logged, and the worker thread lives on."""
    try:
        work(item)
    except Exception:
        log.exception("%s: a handler failed; the message is dropped", where)


class _Mailbox:
    """A queue drained by one worker thread. When full, the oldest item is dropped, so that a
    slow handler sees the newest data and never holds up Zenoh."""

    _CLOSE = object()

    def __init__(self, name: str, work: Callable[[Any], None], size: int) -> None:
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._size = size
        self._work = work
        self._thread = threading.Thread(target=self._drain, name=name, daemon=True)
        self._thread.start()

    def put(self, item: Any) -> None:
        if self._queue.qsize() >= self._size:
            with contextlib.suppress(queue.Empty):
                self._queue.get_nowait()
        self._queue.put(item)

    def close(self) -> None:
        """Finish what is queued, then end the worker."""
        self._queue.put(self._CLOSE)
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout=2.0)

    def _drain(self) -> None:
        while (item := self._queue.get()) is not self._CLOSE:
            _survive(self._work, item, self._thread.name)


class _Feed:
    """A subscription whose samples wait in a Zenoh channel (a ring that drops the oldest when
    full, or a FIFO that holds Zenoh back) and are drained by one worker thread. Zenoh's threads
    never take the GIL for it.

    zenoh-python cannot undeclare a subscriber while a thread waits in its recv(), so close()
    first sends the worker a stop sample, local to this session, behind everything queued. Another
    feed of the session whose key covers this one's gets that sample too, and drops it."""

    _STOP = b"llmdrone/feed-stop/"

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        handler: Callable[[zenoh.Sample], None],
        size: int,
        name: str,
        history: bool = False,
        lossless: bool = False,
    ) -> None:
        self._session = session
        self._key = key
        self._handler = handler
        self._stop_token = self._STOP + uuid.uuid4().bytes
        self._subscriber: Any
        channel: Any = zenoh.handlers.FifoChannel(size) if lossless else zenoh.handlers.RingChannel(size)
        if history:
            self._subscriber = zenoh.ext.declare_advanced_subscriber(
                session,
                key,
                channel,
                history=zenoh.ext.HistoryConfig(detect_late_publishers=True),
                recovery=zenoh.ext.RecoveryConfig(periodic_queries=None, heartbeat=True),
            )
        else:
            self._subscriber = session.declare_subscriber(key, channel)
        self._thread = threading.Thread(target=self._drain, name=name, daemon=True)
        self._thread.start()

    def _drain(self) -> None:
        while True:
            try:
                sample = self._subscriber.recv()
            except zenoh.ZError:
                return
            # Take what else is waiting without blocking: one wake-up for a burst of samples.
            while sample is not None:
                attachment = sample.attachment.to_bytes() if sample.attachment is not None else b""
                if attachment == self._stop_token:
                    return
                if not attachment.startswith(self._STOP):
                    try:  # what a handler raises is logged, and the worker lives on
                        self._handler(sample)
                    except Exception:
                        log.exception("%s: a handler failed; the message is dropped", self._thread.name)
                try:
                    sample = self._subscriber.try_recv()
                except zenoh.ZError:
                    return

    def close(self) -> None:
        concrete = "/".join(c if c != "*" else "_" for c in self._key.split("/") if c != "**")
        self._session.put(
            concrete, b"", attachment=self._stop_token, allowed_destination=zenoh.Locality.SESSION_LOCAL
        )
        self._thread.join(timeout=5.0)
        if not self._thread.is_alive():
            self._subscriber.undeclare()


class Actor:
    """One actor's connection to the bus. Use as a context manager, or call close(). An actor of
    the registry also answers ``<actor>/health`` (actors/health.py)."""

    def __init__(self, name: str, config: zenoh.Config, site: str = keys.DEFAULT_SITE) -> None:
        self.name = name
        self.site = site
        self.session = zenoh.open(config)
        self._stopping = threading.Event()
        self._mailboxes: list[_Mailbox] = []
        self._feeds: list[_Feed] = []
        self._declared: list[Any] = []
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._keys: dict[int, tuple[keys.Topic, str]] = {}
        """Each topic's key on this site, by the topic's id: a frozen dataclass hashes slowly."""
        self._publish_lock = threading.Lock()
        self._log_topic = keys.own(keys.LOGS, name)
        self._trace_topic = keys.own(keys.TRACES, name)
        self._health = Health(name)
        self._alive: Counter[str] = Counter()
        """Tokens seen per actor: a restarted actor's new token can arrive before the old one's end."""
        self._liveliness = self.session.liveliness().declare_subscriber(
            keys.liveliness("*", site), self._on_liveliness, history=True
        )
        # What this actor keeps is published through caches declared now, before anything is said:
        # a recorder that starts at the same moment then finds the cache, and the first plan of a
        # build, seconds later, is in it, instead of racing the cache's own declaration.
        for topic in keys.TOPICS:
            if topic.keep and topic.actor == kind_of(name):
                key = topic.key(site)
                self._publishers[key] = self._declare_publisher(key, topic.keep)
        health = keys.own(keys.HEALTH, name)
        if health is not None:
            self.serve(health, self._health.answer, trace=False)
        self._token = self.session.liveliness().declare_token(keys.liveliness(name, site))

    # --- publish and subscribe ---------------------------------------------------------------------

    def publish(self, topic: keys.Topic, msg: m.Message) -> None:
        cached = self._keys.get(id(topic))
        if cached is None or cached[0] is not topic:
            cached = self._keys[id(topic)] = (topic, topic.key(self.site))
        self.publish_bytes(cached[1], codec.encode(msg), keep=topic.keep)

    def publish_bytes(self, key: str, payload: bytes, *, keep: int = 0) -> None:
        """Publish raw bytes. With keep, the last that many samples stay in this session's cache
        for subscribers that come late or come back (see subscribe's history). Once the actor is
        stopping, a closed session drops them quietly."""
        try:
            publisher = self._publishers.get(key)  # no lock on the hot path: a dict read is atomic
            if publisher is None:
                with self._publish_lock:
                    publisher = self._publishers.get(key)
                    if publisher is None:
                        publisher = self._publishers[key] = self._declare_publisher(key, keep)
            publisher.put(payload)
        except zenoh.ZError:
            if not self.stopping:
                raise

    def _declare_publisher(self, key: str, keep: int) -> Any:
        if not keep:
            return self.session.declare_publisher(key)
        # What is kept must not be dropped on the way either: a full queue holds the publisher back.
        return zenoh.ext.declare_advanced_publisher(
            self.session,
            key,
            congestion_control=zenoh.CongestionControl.BLOCK,
            cache=zenoh.ext.CacheConfig(max_samples=keep),
            publisher_detection=True,
            sample_miss_detection=zenoh.ext.MissDetectionConfig(
                heartbeat=HEARTBEAT_S, sporadic_heartbeat=None
            ),
        )

    def subscribe(
        self,
        topics: keys.Topic | Sequence[keys.Topic],
        handler: Callable[[Any], None],
        *,
        queue_size: int = 1000,
        history: bool = False,
    ) -> None:
        """Call ``handler(message)`` for every valid message on the topics, on one worker thread.
        Several topics share one Zenoh subscriber, on the narrowest key expression that covers
        them, because Zenoh orders samples only within a subscriber. With history, samples that
        publishers keep (Topic.keep) arrive too, from before the subscription or while this
        actor was away, and samples missed on the way are asked for again."""
        by_key = {t.key(self.site): t for t in ([topics] if isinstance(topics, keys.Topic) else topics)}
        lossless = all(t.keep for t in by_key.values())

        def work(sample: zenoh.Sample) -> None:
            # The hot path of every actor: one decode, one call, nothing else.
            sample_key = only_key or str(sample.key_expr)
            topic = by_key.get(sample_key)
            if topic is None:
                return
            try:
                msg = codec.decode(sample.payload.to_bytes(), topic.message)
            except codec.DecodeError as exc:
                self.log("warning", f"dropped a message on {sample_key}: {exc}", key=sample_key)
                return
            try:
                handler(msg)
            except Exception as exc:
                self.log("error", f"handler for {sample_key} failed: {exc!r}", key=sample_key)

        only_key = next(iter(by_key)) if len(by_key) == 1 else ""
        self._feed(_covering(list(by_key)), work, queue_size, history, lossless)

    def decode_or_drop(self, key: str, payload: bytes, type_: type[M]) -> M | None:
        """The message in a payload, or None after logging why it is not one."""
        try:
            return codec.decode(payload, type_)
        except codec.DecodeError as exc:
            self.log("warning", f"dropped a message on {key}: {exc}", key=key)
            return None

    def subscribe_raw(
        self,
        key: str,
        handler: Callable[[tuple[str, bytes]], None],
        *,
        queue_size: int = 1000,
        history: bool = False,
        lossless: bool = False,
    ) -> None:
        """Call ``handler((key, payload))`` for every sample on a key expression. The samples wait
        in a ring buffer that drops the oldest when full, or, lossless, in a FIFO that holds Zenoh
        back instead: for what must never be dropped (commands, observations, plans)."""

        def work(sample: zenoh.Sample) -> None:
            handler((str(sample.key_expr), sample.payload.to_bytes()))

        self._feed(key, work, queue_size, history, lossless)

    def unsubscribe_raw(self, key: str) -> None:
        """End the subscriptions that subscribe_raw declared on a key expression: each worker
        finishes what is queued, then its Zenoh subscriber is undeclared."""
        for feed in [f for f in self._feeds if f._key == key]:
            self._feeds.remove(feed)
            feed.close()

    def _feed(
        self, key: str, work: Callable[[zenoh.Sample], None], queue_size: int, history: bool, lossless: bool
    ) -> None:
        name = f"{self.name}:{key}"
        self._feeds.append(_Feed(self.session, key, work, queue_size, name, history, lossless))

    # --- queries -----------------------------------------------------------------------------------

    def serve(self, topic: keys.Topic, handler: Callable[[Any], m.Message], *, trace: bool = True) -> None:
        """Answer queries on the topic with ``handler(request)``, run on a worker thread. With
        trace, each answered query is mirrored on the bus (see _trace)."""
        if topic.kind != "query":
            raise TypeError(f"{topic.key()} is not a query topic")
        key = topic.key(self.site)

        def work(query: zenoh.Query) -> None:
            start = time.monotonic()
            try:
                payload = query.payload.to_bytes() if query.payload is not None else b""
                try:
                    request = codec.decode(payload, topic.message)
                except codec.DecodeError as exc:
                    self.log("warning", f"rejected a query on {key}: {exc}", key=key)
                    query.reply_err(str(exc).encode())
                    return
                try:
                    reply = handler(request)
                except Exception as exc:
                    self.log("error", f"handler for {key} failed: {exc!r}", key=key)
                    query.reply_err(f"{self.name} failed: {exc}".encode())
                    if trace:
                        self._trace(key, request, None, f"{self.name} failed: {exc}", start)
                    return
                query.reply(key, codec.encode(reply))
                if trace:
                    self._trace(key, request, reply, "", start)
            finally:
                query.drop()

        mailbox = self._mailbox(f"{self.name}:{key}", work, 100)
        self._declared.append(self.session.declare_queryable(key, mailbox.put))

    def _trace(self, key: str, request: m.Message, reply: m.Message | None, error: str, start: float) -> None:
        """Mirror an answered query on the bus, so that a recording holds every command."""
        trace = self._trace_topic
        if trace is None or self.session.is_closed():
            return
        record = m.QueryRecord(
            stamp_ns=time.time_ns(),
            key=key,
            request=codec.to_json(request).decode(),
            reply=codec.to_json(reply).decode() if reply is not None else "",
            error=error,
            duration_s=time.monotonic() - start,
        )
        self.publish(trace, record)

    def query(self, topic: keys.Topic, request: m.Message, *, timeout_s: float) -> Any:
        """Send a request and wait for its typed answer. Raises QueryError on any failure.

        An actor that is still starting is waited for, on its liveliness token, for up to
        STARTUP_WAIT_S of the timeout: a query sent before its queryable exists gets no answer."""
        if topic.kind != "query" or topic.reply is None:
            raise TypeError(f"{topic.key()} is not a query topic")
        key = topic.key(self.site)
        start = time.monotonic()
        if self.wait_for([topic.actor], min(STARTUP_WAIT_S, timeout_s)):
            raise QueryError(
                f"no {topic.actor} actor is running on site {self.site!r} (waited "
                f"{time.monotonic() - start:.1f} s for its liveliness token)",
                m.Failure.UNREACHABLE,
            )
        deadline = start + timeout_s
        while True:
            sent = time.monotonic()
            replies = self.session.get(key, payload=codec.encode(request), timeout=max(deadline - sent, 0.1))
            for reply in replies:
                if reply.ok is None:
                    detail = _text(reply.err.payload) if reply.err is not None else "no detail"
                    raise QueryError(f"{key} answered with an error: {detail}", m.Failure.REFUSED)
                try:
                    return codec.decode(reply.ok.payload.to_bytes(), topic.reply)
                except codec.DecodeError as exc:
                    raise QueryError(f"{key} answered with garbage: {exc}", m.Failure.REFUSED) from exc
            now = time.monotonic()
            if now >= deadline - 0.05:
                raise QueryError(
                    f"no answer on {key} within {now - start:.0f} s: is the {topic.actor} actor stuck?",
                    m.Failure.UNREACHABLE,
                )
            # No reply at once: no queryable matched. The actor holds its token but does not
            # serve yet (it is starting), or it went away; the request was never handled.
            if not self.alive(topic.actor):
                raise QueryError(
                    f"no answer on {key}: the {topic.actor} actor went away after {now - start:.1f} s",
                    m.Failure.UNREACHABLE,
                )
            time.sleep(NOT_SERVING_RETRY_S)

    # --- logs, liveness and stopping -------------------------------------------------------------

    def log(self, level: str, text: str, **fields: object) -> None:
        """Log to stderr and, as a LogMessage, on ``<actor>/log`` so that the recorder keeps it."""
        extra = " ".join(f"{k}={v}" for k, v in fields.items())
        suffix = f" [{extra}]" if extra else ""
        log.log(logging.getLevelName(level.upper()), "%s: %s%s", self.name, text, suffix)
        msg = m.LogMessage(
            stamp_ns=time.time_ns(),
            actor=self.name,
            level=level,  # type: ignore[arg-type]
            text=text,
            fields={k: str(v) for k, v in fields.items()},
        )
        self._health.note(msg)
        if self._log_topic is None or self.session.is_closed():
            return
        self.publish(self._log_topic, msg)

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        parsed = keys.split(str(sample.key_expr))
        if parsed is None:
            return
        actor = parsed[1]
        if sample.kind == zenoh.SampleKind.PUT:
            self._alive[actor] += 1
        elif self._alive[actor] > 0:
            self._alive[actor] -= 1
            log.debug("%s: a token of %s is gone", self.name, actor)

    def alive(self, actor: str) -> bool:
        """Whether an actor of this site holds its liveliness token now."""
        return self._alive[actor] > 0

    def alive_actors(self) -> list[str]:
        """Every actor of this site that holds its liveliness token now, by name."""
        return sorted(name for name, tokens in self._alive.items() if tokens > 0)

    def wait_for(self, actors: Sequence[str], timeout_s: float) -> list[str]:
        """Wait until the given actors are alive; return those still missing at the deadline."""
        deadline = time.monotonic() + timeout_s
        missing = [a for a in actors if not self.alive(a)]
        while missing and time.monotonic() < deadline:
            time.sleep(0.2)
            missing = [a for a in missing if not self.alive(a)]
        return missing

    @property
    def stopping(self) -> bool:
        return self._stopping.is_set()

    def stop(self) -> None:
        self._stopping.set()

    def sleep(self, seconds: float) -> bool:
        """Sleep unless asked to stop; True if the actor should keep going."""
        return not self._stopping.wait(seconds)

    def stop_on_signals(self) -> None:
        """Make SIGINT and SIGTERM ask the actor to stop. Call from the main thread. Under
        `llmdrone up`, a terminal's Ctrl-C is left to the supervisor, which stops the actors in
        order with SIGTERM."""
        if os.environ.get(SUPERVISED_ENV) == "1":
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            call_on_signals(self.stop, [signal.SIGTERM])
        else:
            call_on_signals(self.stop, [signal.SIGTERM, signal.SIGINT])

    def run_until_stopped(self) -> None:
        """Block the main thread until SIGINT or SIGTERM, then close."""
        self.stop_on_signals()
        while not self._stopping.wait(0.5):
            pass
        self.log("info", "stopping")
        self.close()

    def close(self) -> None:
        """Stop the handlers, let them finish what is queued, and close the session. Idempotent."""
        self._stopping.set()
        if self.session.is_closed():
            return
        for feed in self._feeds:
            feed.close()
        for declared in self._declared:
            declared.undeclare()
        for mailbox in self._mailboxes:
            mailbox.close()
        self._liveliness.undeclare()
        self._token.undeclare()
        self.session.close()

    def __enter__(self) -> Actor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- internals -------------------------------------------------------------------------------

    def _mailbox(self, name: str, work: Callable[[Any], None], size: int) -> _Mailbox:
        mailbox = _Mailbox(name, work, size)
        self._mailboxes.append(mailbox)
        return mailbox


def call_on_signals(act: Callable[[], None], signals: Sequence[signal.Signals]) -> Callable[[], None]:
    """Have ``act`` called, on a thread of its own, each time one of these signals comes. Returns
    what puts the previous handlers back. Call from the main thread.

    A Python signal handler runs in the main thread between two bytecodes, and that can be inside
    ``threading.Event.wait`` while the thread holds the Event's lock: a handler that set the Event
    itself would wait for that lock forever, and the actor would never stop (a camera under
    SIGTERM, in a full test run). So the handler only writes a byte to a pipe."""
    read_fd, write_fd = os.pipe()
    os.set_blocking(write_fd, False)

    def on_signal(*_: object) -> None:
        with contextlib.suppress(BlockingIOError):  # a full pipe already holds a wake-up
            os.write(write_fd, b"!")

    def watch() -> None:
        while os.read(read_fd, 64):
            act()
        os.close(read_fd)

    previous = {sig: signal.signal(sig, on_signal) for sig in signals}
    threading.Thread(target=watch, name="signals", daemon=True).start()

    def restore() -> None:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        os.close(write_fd)

    return restore


def _covering(key_list: list[str]) -> str:
    """The narrowest key expression, ``prefix/**``, that matches every key given."""
    if len(key_list) == 1:
        return key_list[0]
    split = [k.split("/") for k in key_list]
    common = []
    for chunks in zip(*split, strict=False):
        if len(set(chunks)) > 1:
            break
        common.append(chunks[0])
    return "/".join([*common, "**"])


def _text(payload: zenoh.ZBytes) -> str:
    return payload.to_bytes().decode("utf-8", "replace")


def setup_logging(verbose: bool = False) -> None:
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.INFO,
        format="%(asctime)s %(levelname)-7s %(message)s",
        datefmt="%H:%M:%S",
        stream=sys.stderr,
    )
    # cflib narrates every connection step at INFO; its warnings and errors are what matter here.
    logging.getLogger("cflib").setLevel(logging.DEBUG if verbose else logging.WARNING)
