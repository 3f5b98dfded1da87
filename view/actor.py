"""The view actor: a live Foxglove view of a running build, over the Foxglove WebSocket protocol
(foxglove-sdk's server). Its channels are the recording's Foxglove views (foxglove.py), made by the
same code from the same bus messages: the camera with vision's overlays, the logs, the transforms,
the plan and the observed blocks, the drone's state and the build's progress.

It costs nothing while nobody looks: it subscribes to a channel's bus keys only while a client
subscribes to that channel, and to none at all with no client (camera frames above all). Nothing
it does holds the bus up: each bus key has its own queue and worker (actors/runtime.py), a ring
that drops the oldest for camera frames and the other streams, and a lossless one for what
publishers keep (plans, observations, progress); and logging to the server never blocks. A client
that falls behind loses the oldest messages of its own outbox (foxglove-sdk holds BACKLOG of them
per client, of every channel: a plan too, once it is that old), never anything on the bus or of
another client. Each scene message carries the whole plan, or every block seen, and every new
subscription to a channel hears what publishers kept again, so a later message or a
resubscription restores what was lost.
"""

from __future__ import annotations

import argparse
import socket
import threading
import time
from collections.abc import Sequence

import foxglove
from foxglove.websocket import ChannelView, Client, ServerListener

from llmdrone.actors.registry import OldSpelling, add_grid_argument, pad_layout
from llmdrone.actors.runtime import Actor
from llmdrone.base.net import is_loopback
from llmdrone.recorder import images
from llmdrone.recorder.foxglove import (
    CAMERA_CHANNELS,
    IMAGE,
    SITE_CHANNELS,
    TF,
    FoxgloveViews,
    View,
    message_encoding,
)
from llmdrone.schemas import keys
from llmdrone.schemas import messages as m
from llmdrone.schemas.pad import PadLayout

DEFAULT_PORT = 8765
BACKLOG = 256
"""Messages foxglove-sdk holds for a client that falls behind, about 8 s of 30 fps frames; past
that it drops the oldest."""
FRAMES_QUEUE = 4
STREAM_QUEUE = 200
KEPT_QUEUE = 10_000
VIEWED_CAMERAS = (*keys.DEFAULT_CAMERAS, keys.SIM_OBLIQUE_CAMERA)


def tunnel_hint(port: int, host: str = "THIS_HOST") -> str:
    """How to watch from another host: through an SSH tunnel to this host's loopback port."""
    return f"`ssh -L {port}:127.0.0.1:{port} {host}`, then connect Foxglove to ws://127.0.0.1:{port}"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--bind",
        "--host",
        action=OldSpelling,
        dest="bind",
        default="127.0.0.1",
        metavar="ADDRESS",
        help="address to serve on (--host is its old spelling; default 127.0.0.1: this host only). "
        "The view has no authentication, so to watch from another host, tunnel it over SSH rather "
        "than serve on another address: " + tunnel_hint(DEFAULT_PORT),
    )
    parser.add_argument(
        "--port",
        type=int,
        default=DEFAULT_PORT,
        help=f"port to serve on; 0 picks a free one (default {DEFAULT_PORT})",
    )
    parser.add_argument(
        "--camera",
        action="append",
        default=[],
        metavar="NAME",
        help="a camera to show, by its frames' name (repeatable; default "
        f"{', '.join(VIEWED_CAMERAS)}: the sim's two and a camera actor's; `up --deployment` passes "
        "every camera of the file)",
    )
    add_grid_argument(parser)


class LiveView(ServerListener):
    """A site's Foxglove channels, fed from the bus while clients subscribe to them."""

    def __init__(self, actor: Actor, layout: PadLayout, cameras: Sequence[str]) -> None:
        self.actor = actor
        self.context = foxglove.Context()
        self._views = FoxgloveViews(layout)
        self._views_lock = threading.Lock()
        site = actor.site
        wanted = [(c, c.topic(site)) for c in SITE_CHANNELS]
        wanted += [(c, c.topic(site, camera)) for camera in cameras for c in CAMERA_CHANNELS]
        self._channels: dict[str, foxglove.Channel] = {}
        self._keys: dict[int, set[str]] = {}
        """The bus keys each channel is made from, by the channel's id."""
        for channel, topic in wanted:
            live = foxglove.Channel(
                topic,
                schema=channel.schema,
                message_encoding=message_encoding(channel.schema),
                context=self.context,
            )
            self._channels[topic] = live
            self._keys[live.id()] = {source.key(site) for source in channel.sources}
        self._kept = {t.key(site) for t in keys.TOPICS if t.keep}
        self._watching: set[tuple[int, int]] = set()
        """(client, channel) of every subscription of a client."""
        self._heard_again: set[str] = set()
        """Kept keys to subscribe to again, so that a new subscriber hears what was kept."""
        self._lock = threading.Lock()
        self._changed = threading.Event()
        self._stopped = False
        self.subscribed: set[str] = set()
        """The bus keys subscribed to now."""
        self._worker = threading.Thread(target=self._follow, name="view-subscriptions", daemon=True)
        self._worker.start()

    # --- what clients ask for (called on foxglove-sdk's threads: never blocks) ----------------------

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        with self._lock:
            self._watching.add((client.id, channel.id))
            self._heard_again |= self._keys.get(channel.id, set()) & self._kept
        if channel.topic == TF.topic(self.actor.site):
            with self._views_lock:
                pad = self._views.pad(self.actor.site, time.time_ns())
            self._log(pad, time.time_ns())
        self._changed.set()

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
        with self._lock:
            self._watching.discard((client.id, channel.id))
        self._changed.set()

    # --- the bus subscriptions that follow them ------------------------------------------------------

    def _follow(self) -> None:
        while self._changed.wait() and not self._stopped:
            self._changed.clear()
            with self._lock:
                wanted = set[str]().union(*(self._keys.get(c, set()) for _, c in self._watching))
                again, self._heard_again = self._heard_again & wanted, set()
            for key in sorted(self.subscribed - wanted | again & self.subscribed):
                self.actor.unsubscribe_raw(key)
                self.subscribed.discard(key)
            for key in sorted(wanted - self.subscribed):
                self._subscribe(key)
                self.subscribed.add(key)

    def _subscribe(self, key: str) -> None:
        if key in self._kept:
            self.actor.subscribe_raw(key, self._on_sample, queue_size=KEPT_QUEUE, history=True, lossless=True)
        elif key == keys.CAMERA_FRAME.key(self.actor.site):
            self.actor.subscribe_raw(key, self._on_sample, queue_size=FRAMES_QUEUE)
        else:
            self.actor.subscribe_raw(key, self._on_sample, queue_size=STREAM_QUEUE)

    def _on_sample(self, sample: tuple[str, bytes]) -> None:
        key, payload = sample
        topic = keys.topic_of(key)
        msg = self.actor.decode_or_drop(key, payload, topic.message) if topic else None
        now = time.time_ns()
        if isinstance(msg, m.Frame):
            channel = self._channels.get(IMAGE.topic(self.actor.site, msg.camera))
            if channel is not None and images.storable(msg):
                channel.log(images.encode(msg), log_time=now)
        elif msg is not None:
            with self._views_lock:
                views = self._views.views(self.actor.site, msg, now)
            self._log(views, now)

    def _log(self, views: Sequence[View], log_time_ns: int) -> None:
        for view in views:
            channel = self._channels.get(view.topic)
            if channel is not None:
                channel.log(view.data, log_time=log_time_ns)

    def close(self) -> None:
        self._stopped = True
        self._changed.set()
        self._worker.join(timeout=10)
        for key in sorted(self.subscribed):
            self.actor.unsubscribe_raw(key)
        self.subscribed.clear()


def run(actor: Actor, args: argparse.Namespace) -> None:
    live = LiveView(actor, pad_layout(args), args.camera or VIEWED_CAMERAS)
    try:
        server = foxglove.start_server(
            name=f"llmdrone {actor.site}",
            host=args.bind,
            port=args.port,
            server_listener=live,
            context=live.context,
            message_backlog_size=BACKLOG,
        )
    except RuntimeError as exc:
        live.close()
        raise SystemExit(f"view: cannot serve on {args.bind}:{args.port}: {exc}") from None
    if not is_loopback(args.bind):
        actor.log("warning", f"serving on {args.bind}, which other hosts can reach, with no authentication")
    actor.log(
        "info",
        f"view ready: connect Foxglove to ws://{args.bind}:{server.port} (site {actor.site}); from another "
        f"host: {tunnel_hint(server.port, socket.gethostname())}",
    )
    actor.stop_on_signals()
    try:
        while actor.sleep(0.5):
            pass
    finally:
        server.stop()
        live.close()
