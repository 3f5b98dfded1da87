"""`llmdrone replay`: publish a recording's messages back on their keys with their timing.

`--replace ACTOR` leaves out what those actors published and runs them live instead, against the
recorded inputs; `--compare` then says where their new outputs differ from the recorded ones.
Queries are recorded too, on each server's ``<actor>/trace``: replay answers the live actors'
queries to recorded actors from those records (and holds those actors' liveliness tokens), and
sends the live actors the recorded commands that nobody live would send, such as the build
request to a replaced planner. So `--replace planner` re-runs a build.
"""

from __future__ import annotations

import functools
import json
import select
import sys
import termios
import threading
import time
import tty
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from contextlib import AbstractContextManager, contextmanager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
from mcap.reader import make_reader

from llmdrone.actors.runtime import Actor, QueryError
from llmdrone.recorder.actor import KeyFilter
from llmdrone.recorder.mcapfile import read_messages
from llmdrone.schemas import codec, keys
from llmdrone.schemas import messages as m

ROUTES_SETTLE_S = 0.5
"""Time for a new session's publishers to learn where the subscribers are."""
OUTPUTS_WAIT_S = 30.0
"""How long --compare waits after the last message for the live actors to have published as
many of each kept output as the recording holds: on a busy machine, seconds."""
_VOLATILE = ("_ns", "elapsed_s", "latency_s", "lift_px", "block_px")
"""Fields that measure timing, or what the frames that happened to come showed: the pickup
watch's feature lift over three frames, and a block's image area, taken from the pad's pose of
the latest AprilTag sync, which moves by a pixel or so from frame to frame (a full test run's
replay saw 1727 against 1726)."""


@dataclass(frozen=True)
class Item:
    log_time_ns: int
    key: str
    msg: m.Message


@dataclass(frozen=True)
class Options:
    rate: float = 1.0
    loop: bool = False
    start_offset_s: float = 0.0
    duration_s: float = 0.0
    include: Sequence[str] = ()
    exclude: Sequence[str] = ()
    replace: Sequence[str] = ()
    site: str | None = None


def load(path: Path, options: Options) -> tuple[list[Item], list[Item]]:
    """The messages to publish, and the recorded outputs of the replaced actors."""
    wanted = KeyFilter(options.include, options.exclude)
    play: list[Item] = []
    replaced: list[Item] = []
    start: int | None = None
    for key, msg, log_time in read_messages(path):
        start = log_time if start is None else start
        offset_s = (log_time - start) / 1e9
        if offset_s < options.start_offset_s:
            continue
        if options.duration_s and offset_s > options.start_offset_s + options.duration_s:
            break
        if not wanted(key):
            continue
        parsed = keys.split(key)
        assert parsed is not None
        _, actor, topic = parsed
        if options.site:
            key = f"{keys.ROOT}/{options.site}/{actor}/{topic}"
        (replaced if actor in options.replace else play).append(Item(log_time, key, msg))
    return play, replaced


def recorded_grid(path: Path, default: int = 10) -> int:
    """The pad size the recording's recorder was told, for live actors that need it."""
    with path.open("rb") as f:
        for record in make_reader(f).iter_metadata():
            if record.name == "llmdrone":
                config = json.loads(record.metadata.get("config", "{}"))
                return int(config.get("grid", default))
    return default


@dataclass
class Controls:
    """Pause and single-step, driven from the keyboard when replay runs in a terminal."""

    paused: threading.Event = field(default_factory=threading.Event)
    steps: threading.Semaphore = field(default_factory=lambda: threading.Semaphore(0))
    quit: threading.Event = field(default_factory=threading.Event)

    def wait_turn(self) -> float | None:
        """Block while paused, unless a step is asked for. Returns the seconds spent waiting, or
        None once asked to quit."""
        start = time.monotonic()
        while self.paused.is_set() and not self.quit.is_set():
            if self.steps.acquire(timeout=0.1):
                break
        return None if self.quit.is_set() else time.monotonic() - start


@contextmanager
def keyboard(controls: Controls) -> Iterator[None]:
    """Space pauses and resumes, s steps one message while paused, q quits."""
    if not sys.stdin.isatty():
        yield
        return
    fd = sys.stdin.fileno()
    saved = termios.tcgetattr(fd)
    tty.setcbreak(fd)
    done = threading.Event()

    def read_keys() -> None:
        while not done.is_set():
            if not select.select([sys.stdin], [], [], 0.1)[0]:
                continue
            key = sys.stdin.read(1)
            if key == " ":
                if controls.paused.is_set():
                    controls.paused.clear()
                else:
                    controls.paused.set()
                print(
                    "replay: paused (s steps, space resumes)"
                    if controls.paused.is_set()
                    else "replay: playing",
                    file=sys.stderr,
                )
            elif key == "s":
                controls.steps.release()
            elif key == "q":
                controls.quit.set()

    thread = threading.Thread(target=read_keys, daemon=True)
    thread.start()
    print("replay: space pauses, s steps, q quits", file=sys.stderr)
    try:
        yield
    finally:
        done.set()
        thread.join(1.0)
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)


@dataclass(frozen=True)
class Command(Item):
    """A recorded query that replay sends to a live actor, at its recorded time."""

    topic: keys.Topic = keys.PLANNER_BUILD


def commands_for_live(replaced: list[Item], replace: Sequence[str]) -> list[Command]:
    """The recorded queries to replaced actors that no live actor would ask, as commands."""
    out = []
    for item in replaced:
        if not isinstance(item.msg, m.QueryRecord):
            continue
        topic = keys.topic_of(item.msg.key)
        if topic is None or topic.kind != "query" or any(a in replace for a in topic.askers):
            continue
        request = codec.from_json(item.msg.request.encode(), topic.message)
        out.append(Command(item.log_time_ns, item.msg.key, request, topic))
    return out


class RecordedAnswers:
    """Answers queries to the recorded (not replaced) actors with the replies they gave."""

    def __init__(self, items: list[Item]) -> None:
        self._replies: dict[str, list[tuple[dict[str, Any], str]]] = {}
        for item in items:
            if isinstance(item.msg, m.QueryRecord) and item.msg.reply:
                topic = keys.topic_of(item.msg.key)
                if topic is not None and topic.kind == "query":
                    request = codec.from_json(item.msg.request.encode(), topic.message)
                    self._replies.setdefault(item.msg.key.split("/", 2)[2], []).append(
                        (_comparable(request), item.msg.reply)
                    )

    def actors(self) -> set[str]:
        return {key.split("/")[0] for key in self._replies}

    def serve(self, actor: Actor) -> None:
        for key in self._replies:
            topic = keys.topic_of(f"{keys.ROOT}/{actor.site}/{key}")
            if topic is not None and topic.reply is not None:
                actor.serve(topic, functools.partial(self._answer, key, topic.reply))

    def _answer(self, key: str, reply_type: type[m.Message], request: m.Message) -> m.Message:
        wanted = _comparable(request)
        recorded = self._replies[key]
        for i, (asked, reply) in enumerate(recorded):
            if asked == wanted:
                del recorded[i]
                return codec.from_json(reply.encode(), reply_type)
        raise LookupError(f"the recording holds no answer on {key} to {wanted}; the run has diverged")


def play(actor: Actor, items: Sequence[Item], options: Options, controls: Controls) -> int:
    """Publish the items with their recorded spacing divided by the rate, and send the commands
    among them as queries, each on a thread of its own. Returns how many."""
    published = 0
    while items:
        base = items[0].log_time_ns
        started = time.monotonic()
        for item in items:
            waited = controls.wait_turn()
            if waited is None:
                return published
            started += waited  # the timeline resumes where it was paused
            if not controls.paused.is_set():
                delay = started + (item.log_time_ns - base) / 1e9 / options.rate - time.monotonic()
                if delay > 0 and controls.quit.wait(delay):
                    return published
            if isinstance(item, Command):
                threading.Thread(target=_send, args=(actor, item), daemon=True).start()
            else:
                # As its recorded publisher did: what it kept is never dropped on a full queue.
                topic = keys.topic_of(item.key)
                actor.publish_bytes(item.key, codec.encode(item.msg), keep=topic.keep if topic else 0)
            published += 1
        if not options.loop:
            break
    return published


def _comparable(msg: m.Message) -> dict[str, Any]:
    return {k: v for k, v in msgspec.structs.asdict(msg).items() if not k.endswith(_VOLATILE)}


_UNJUDGED = frozenset((*keys.LOGS.values(), *keys.TRACES.values()))
"""Kept topics that --compare leaves out: logs and query traces."""


def _compared(key: str) -> bool:
    """Whether --compare compares what is published on this key: what its publisher keeps, but
    not logs and query traces."""
    topic = keys.topic_of(key)
    return topic is not None and topic.keep == keys.KEEP and topic not in _UNJUDGED


def compare(recorded: list[Item], live: list[Item]) -> list[str]:
    """Lines that say, key by key, where the live outputs differ from the recorded ones. Only
    what a publisher keeps (Topic.keep: observations, pickups, plans, events) is compared:
    streams sampled in time, like the pad's pose or vision's overlays, differ with the timing."""
    lines = []
    topics = sorted({i.key.split("/", 2)[2] for i in [*recorded, *live] if _compared(i.key)})
    for topic in topics:
        old = [_comparable(i.msg) for i in recorded if i.key.endswith(topic)]
        new = [_comparable(i.msg) for i in live if i.key.endswith(topic)]
        differ = [n for n, (a, b) in enumerate(zip(old, new, strict=False)) if a != b]
        status = "same" if not differ and len(old) == len(new) else "DIFFERENT"
        lines.append(f"{topic}: {len(old)} recorded, {len(new)} live, {len(differ)} differ: {status}")
        for n in differ[:3]:
            changed = {k: (old[n][k], new[n].get(k)) for k in old[n] if old[n][k] != new[n].get(k)}
            lines.append(f"  #{n}: {changed}")
    return lines


StartActors = Callable[[Sequence[str], int, str], AbstractContextManager[list[str]]]
"""Runs the named actors live on a grid and a site while the context lasts, and yields the
endpoints that reach them: the app's supervisor, which this layer does not start itself."""


def run_replay(args: Any, start_actors: StartActors) -> int:
    """The `llmdrone replay` command: run the replacing actors (or join a router where they
    run), play the recording, and compare."""
    from llmdrone.actors.runtime import setup_logging, zenoh_config
    from llmdrone.recorder.mcapfile import RecordingError

    setup_logging(args.verbose)
    options = Options(
        args.rate,
        args.loop,
        args.start_offset,
        args.duration,
        args.include,
        args.exclude,
        args.replace,
        args.site,
    )
    try:
        items, replaced = load(args.file, options)
        grid = recorded_grid(args.file)
    except (OSError, RecordingError) as exc:
        print(f"replay: {exc}", file=sys.stderr)
        return 2
    if not items:
        print("replay: nothing to play with these filters", file=sys.stderr)
        return 2
    site = args.site or keys.split(items[0].key)[0]  # type: ignore[index]
    answers = RecordedAnswers(items)
    timeline: list[Item] = sorted(
        [*items, *commands_for_live(replaced, args.replace)], key=lambda i: i.log_time_ns
    )
    live: list[Item] = []
    stand_ins: list[Any] = []
    """Liveliness tokens of the recorded actors that replay answers for."""
    controls = Controls()
    running = nullcontext(args.connect) if args.connect else start_actors(args.replace, grid, site)
    with running as endpoint, Actor("replay", zenoh_config(connect=endpoint), site) as actor:
        if args.replace:
            missing = actor.wait_for(args.replace, 60)
            if missing:
                print(f"replay: {', '.join(missing)} did not start", file=sys.stderr)
                return 2
            for name in args.replace:
                actor.subscribe_raw(
                    f"{keys.ROOT}/{site}/{name}/**",
                    lambda s: _keep(live, s),
                )
            answers.serve(actor)
            for name in sorted(answers.actors() - set(args.replace)):
                stand_ins.append(actor.session.liveliness().declare_token(keys.liveliness(name, site)))
        time.sleep(ROUTES_SETTLE_S)
        print(f"replay: {len(items)} messages from {args.file} at {args.rate:g}x", file=sys.stderr)
        with keyboard(controls):
            count = play(actor, timeline, options, controls)
        if args.compare:
            _wait_for_outputs(replaced, live, OUTPUTS_WAIT_S)
        for token in stand_ins:
            token.undeclare()
    print(f"replay: published {count} messages")
    if not args.compare:
        return 0
    lines = compare(replaced, live)
    print("\n".join(lines) if lines else "replay: the replaced actors published nothing to compare")
    return 1 if any("DIFFERENT" in line for line in lines) else 0


def _wait_for_outputs(recorded: list[Item], live: list[Item], timeout_s: float) -> None:
    """Until live holds as many of each kept output as recorded, or timeout_s has passed."""
    wanted = Counter(i.key for i in recorded if _compared(i.key))
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        have = Counter(i.key for i in list(live))
        if all(have[key] >= count for key, count in wanted.items()):
            return
        time.sleep(0.1)


def _send(actor: Actor, command: Command) -> None:
    try:
        actor.query(command.topic, command.msg, timeout_s=60)
    except QueryError as exc:
        print(f"replay: the recorded command on {command.key} got no answer: {exc}", file=sys.stderr)


def _keep(live: list[Item], sample: tuple[str, bytes]) -> None:
    key, payload = sample
    topic = keys.topic_of(key)
    if topic is not None:
        try:
            live.append(Item(time.time_ns(), key, codec.decode(payload, topic.message)))
        except codec.DecodeError:
            return
