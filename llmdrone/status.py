"""List every actor that is up on a site: its host, pid, version, uptime, restarts and last
warning or error. Each actor answers on ``<actor>/health`` itself; one that holds its liveliness
token but does not answer is listed as silent.

With --deployment FILE, exit 1 when an actor of the file is not up (only --host's actors, with
--host), and name it, so that a script can wait for a deployment. Without a file, exit 1 when
no actor is up. Exit 2 when the site cannot be reached. --watch refreshes until Ctrl-C or
--count refreshes; --json writes a line of JSON a refresh, for scripts.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, TextIO

import msgspec
import zenoh

from llmdrone import deployment, security
from llmdrone.actors.runtime import call_on_signals
from llmdrone.base.errors import LlmDroneError
from llmdrone.schemas import codec, keys
from llmdrone.schemas import messages as m
from llmdrone.schemas.actors import kind_of

if TYPE_CHECKING:
    from llmdrone.actors.runtime import Actor

PROBLEM_CHARS = 72
"""How much of an actor's last warning or error the table shows."""


class Place(msgspec.Struct, frozen=True):
    """An actor of a deployment file on its host."""

    host: str
    actor: str


class Silent(msgspec.Struct, frozen=True):
    actor: str
    reason: str


class Status(msgspec.Struct, frozen=True):
    """One look at a site: what --json writes."""

    site: str
    via: str
    """The endpoints this session reached the site through."""
    up: list[m.ActorHealth]
    silent: list[Silent]
    missing: list[Place]
    """The deployment file's actors that are not up; empty without a file."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--timeout",
        type=float,
        default=3.0,
        metavar="S",
        help="seconds to wait for the router, and for the actors' answers (default 3)",
    )
    parser.add_argument("--json", action="store_true", help="write JSON, a line a refresh, for scripts")
    parser.add_argument("--watch", action="store_true", help="refresh until Ctrl-C")
    parser.add_argument(
        "--interval", type=float, default=2.0, metavar="S", help="seconds between refreshes (default 2)"
    )
    parser.add_argument(
        "--count",
        type=int,
        default=0,
        metavar="N",
        help="with --watch, stop after N refreshes (default 0: never)",
    )


def main(args: argparse.Namespace, open_actor: Callable[..., Actor]) -> int:
    """Look, and exit 0, 1 when an actor is missing (or none is up), 2 when the site cannot be
    reached. ``open_actor`` is the CLI's: it opens the session of the connection options."""
    expected: list[Place] | None = None
    if args.deployment:
        try:
            d = deployment.load(args.deployment)
            expected = expected_actors(d, args.host)
        except LlmDroneError as exc:
            print(f"status: {exc}", file=sys.stderr)
            return 2
        # Without --host, the session goes through the router of the file's first host.
        args = argparse.Namespace(**{**vars(args), "host": args.host or d.router_hosts()[0]})
    with open_actor("status", args, identity=security.VIEWER, wait_s=args.timeout) as actor:
        return run(actor, args, expected, sys.stdout)


def expected_actors(d: deployment.Deployment, host: str) -> list[Place]:
    """The actors of a deployment file, or of one of its hosts."""
    if host:
        deployment.host_of(d, host)
    hosts = [host] if host else list(d.hosts)
    return [Place(name, actor) for name in hosts for actor in d.hosts[name].actors]


def run(actor: Actor, args: argparse.Namespace, expected: list[Place] | None, out: TextIO) -> int:
    """Look once, or with --watch until Ctrl-C or --count looks, and judge the last look."""
    stop = threading.Event()
    restore = call_on_signals(stop.set, [signal.SIGINT])
    try:
        looks = 0
        while True:
            status = look(actor, expected or [], args.timeout)
            show(status, out, as_json=args.json, clear=args.watch and not args.json and out.isatty())
            looks += 1
            if not args.watch or looks == args.count or stop.wait(args.interval):
                break
    finally:
        restore()
    complaint = judge(status, expected, args.timeout)
    if complaint:
        print(f"status: {complaint}", file=sys.stderr)
    return 1 if complaint else 0


def look(actor: Actor, expected: list[Place], timeout_s: float) -> Status:
    """Ask every actor of the registry how it is, all at once, and see who holds a token."""
    request = codec.encode(m.HealthRequest())
    pending = {
        (name, key): actor.session.get(
            key,
            payload=request,
            target=zenoh.QueryTarget.ALL,
            consolidation=zenoh.ConsolidationMode.NONE,  # every copy of an actor answers
            timeout=timeout_s,
        )
        for name, topic in keys.HEALTH.items()
        for key in keys.every_instance(topic, actor.site)
    }
    up: list[m.ActorHealth] = []
    trouble: dict[str, str] = {}
    for (name, _), replies in pending.items():
        for reply in replies:
            answer = _health(reply)
            if isinstance(answer, str):
                trouble[name] = answer
            else:
                up.append(answer)
    answered = {h.actor for h in up}
    waited = f"holds its liveliness token but did not answer within {timeout_s:g} s"
    holders = [name for name in actor.alive_actors() if kind_of(name) in keys.HEALTH]
    silent = [
        Silent(name, trouble.get(kind_of(name), waited))
        for name in sorted({*trouble, *holders})
        if name not in answered
    ]
    found = {(h.host, h.actor) for h in up}
    quiet = {s.actor for s in silent}
    missing = [p for p in expected if (p.host, p.actor) not in found and p.actor not in quiet]
    up.sort(key=lambda h: (h.actor, h.host, h.pid))
    return Status(actor.site, _via(actor.session), up, silent, missing)


def _health(reply: zenoh.Reply) -> m.ActorHealth | str:
    """An actor's answer, or what was wrong with it."""
    if reply.ok is None:
        detail = reply.err.payload.to_bytes().decode("utf-8", "replace") if reply.err else "no detail"
        return f"answered with an error: {detail}"
    try:
        return codec.decode(reply.ok.payload.to_bytes(), m.ActorHealth)
    except codec.DecodeError as exc:
        return f"answered with garbage: {exc}"


def _via(session: zenoh.Session) -> str:
    return ", ".join(sorted({link.dst for link in session.info.links()})) or "no link"


def judge(status: Status, expected: list[Place] | None, timeout_s: float) -> str:
    """What is wrong with a look, or "" when nothing is."""
    if status.missing:
        return "not up: " + ", ".join(f"{p.actor} on {p.host}" for p in status.missing)
    wanted = {p.actor for p in expected or []}
    silent = [s for s in status.silent if s.actor in wanted]
    if silent:
        return "not up: " + ", ".join(f"{s.actor} (silent: {s.reason})" for s in silent)
    if expected is not None or status.up or status.silent:
        return ""
    return (
        f"no actor is up on site {status.site!r}: none answered on {keys.ROOT}/{status.site}/<actor>/health "
        f"within {timeout_s:g} s, and none holds a liveliness token (connected to {status.via}). Is "
        f"`llmdrone up` running with --site {status.site}?"
    )


def show(status: Status, out: TextIO, *, as_json: bool, clear: bool) -> None:
    if as_json:
        out.write(msgspec.json.encode(status).decode() + "\n")
    else:
        out.write(("\x1b[H\x1b[2J" if clear else "") + table(status, time.time_ns()) + "\n")
    out.flush()


def table(status: Status, now_ns: int) -> str:
    """A header line, then an aligned table: the actors up, the silent, the missing."""
    rows = [["ACTOR", "HOST", "PID", "VERSION", "UPTIME", "RESTARTS", "LAST WARNING OR ERROR"]]
    for h in status.up:
        problem = _problem(h.last_problem, now_ns)
        rows.append([h.actor, h.host, str(h.pid), h.version, duration(h.uptime_s), str(h.restarts), problem])
    rows += [[s.actor, "?", "?", "?", "?", "?", f"SILENT: {s.reason}"] for s in status.silent]
    rows += [[p.actor, p.host, "-", "-", "-", "-", "MISSING: not up"] for p in status.missing]
    groups = ((status.silent, "silent"), (status.missing, "missing"))
    counts = f"{len(status.up)} up" + "".join(f", {len(group)} {word}" for group, word in groups if group)
    header = f"site {status.site} via {status.via} at {time.strftime('%H:%M:%S')}: {counts}"
    return "\n".join([header, *_aligned(rows)])


def _aligned(rows: list[list[str]]) -> Iterable[str]:
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]) - 1)]
    for row in rows:
        yield "  ".join([*(cell.ljust(w) for cell, w in zip(row, widths, strict=False)), row[-1]]).rstrip()


def _problem(log: m.LogMessage | None, now_ns: int) -> str:
    if log is None:
        return "-"
    text = f"{log.level} {duration((now_ns - log.stamp_ns) / 1e9)} ago: {log.text}"
    return text if len(text) <= PROBLEM_CHARS else text[: PROBLEM_CHARS - 1] + "…"


def duration(seconds: float) -> str:
    """``45s``, ``3m05s``, ``2h03m``, ``4d02h``."""
    s = max(int(seconds), 0)
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    if s < 86400:
        return f"{s // 3600}h{s % 3600 // 60:02d}m"
    return f"{s // 86400}d{s % 86400 // 3600:02d}h"
