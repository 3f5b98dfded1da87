"""Every key expression on the bus: ``llmdrone/<site>/<actor>/<topic>``.

A site is one build pad with its actors; several sites can share a Zenoh network. Each topic is
declared once here, with the message type that travels on it, so that a subscriber, the recorder
and the garbage test all agree on what a key carries.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

from . import messages as m
from .actors import MANY, NAMES, instance_of, kind_of

ROOT = "llmdrone"
DEFAULT_SITE = "local"

Kind = Literal["pub", "query"]


@dataclass(frozen=True)
class Topic:
    actor: str
    """The actor that publishes on this key, or that answers queries on it."""
    name: str
    message: type[m.Message]
    """The type of what travels on the key: the request, for a query topic."""
    kind: Kind = "pub"
    reply: type[m.Message] | None = None
    """For a query topic, the type of the answer."""
    askers: tuple[str, ...] = ()
    """For a query topic, who may ask: the access control of a secured site allows no one else."""
    also_from: tuple[str, ...] = ()
    """Other actors that publish on this key (the sim stands in for the camera)."""
    keep: int = 0
    """Samples the publisher keeps for subscribers that come late or come back (the recorder,
    a restarted planner); 0 for streams where only the latest matters, like camera frames."""

    def key(self, site: str = DEFAULT_SITE) -> str:
        return f"{ROOT}/{site}/{self.actor}/{self.name}"


KEEP = 1000
"""How many samples of a topic that must not be lost its publisher keeps."""

CAMERA_FRAME = Topic("camera", "frame", m.Frame, also_from=("sim",))
DEFAULT_CAMERAS = ("sim", "camera")
"""Frames' camera names: the sim's overhead camera, and the camera actor's default --name. Every
camera publishes on CAMERA_FRAME and CAMERA_INFO; the name in each message tells them apart."""
SIM_OBLIQUE_CAMERA = "oblique"
"""The frames' name of the sim's second, oblique camera (`sim --oblique`)."""


def camera_name(actor: str) -> str:
    """The frames' name a camera actor gives without --name: its instance's (camera-side gives
    side), or camera."""
    return instance_of(actor) or DEFAULT_CAMERAS[1]


CAMERA_INFO = Topic("camera", "info", m.CameraInfo, also_from=("sim",))
PLANNER_BUILD = Topic("planner", "build", m.DesignRequest, "query", m.BuildAccepted, askers=("operator",))
PLANNER_PLAN = Topic("planner", "plan", m.Plan, keep=KEEP)
PLANNER_PROGRESS = Topic("planner", "progress", m.BuildProgress, keep=KEEP)
PLANNER_RESULT = Topic("planner", "result", m.BuildResult, keep=KEEP)
PLANNER_LLM = Topic("planner", "llm", m.LlmExchange, keep=KEEP)
PLANNER_STATUS = Topic("planner", "status", m.StatusRequest, "query", m.BuildStatus, askers=("operator",))
COORDSYNC_PLACE = Topic("coordsync", "place", m.PlaceRequest, "query", m.PlaceResult, askers=("planner",))
DRONE_PLACE = Topic("drone", "place", m.DroneTarget, "query", m.PlaceResult, askers=("coordsync",))
DRONE_EVENT = Topic("drone", "event", m.DroneEvent, keep=KEEP)
VISION_OBSERVATION = Topic("vision", "observation", m.Observation, keep=KEEP)
VISION_PAD = Topic("vision", "pad", m.PadPose, keep=1)
VISION_PICKUP = Topic("vision", "pickup", m.PickupObservation, keep=KEEP)
VISION_OVERLAY = Topic("vision", "overlay", m.VisionOverlay)
VISION_SCENE = Topic("vision", "scene", m.SceneRequest, "query", m.SceneState, askers=("planner",))
DRONE_STATE = Topic("drone", "state", m.DroneState)
DRONE_REFILL = Topic("drone", "refill", m.SupplyRefill, "query", m.SupplyState, askers=("operator",))
DRONE_STOP = Topic("drone", "stop", m.EmergencyStop, "query", m.EmergencyStopped, askers=("operator",))
SIM_TRUTH = Topic("sim", "truth", m.SimTruth)
SIM_REFILL = Topic("sim", "refill", m.SupplyRefill, "query", m.SupplyState, askers=("operator",))

LOGS = {actor: Topic(actor, "log", m.LogMessage) for actor in NAMES}
"""Every actor publishes LogMessage on ``<actor>/log``."""
TRACES = {actor: Topic(actor, "trace", m.QueryRecord, keep=KEEP) for actor in NAMES}
"""Every actor that answers queries mirrors each one, with its reply, on ``<actor>/trace``."""
HEALTH = {
    actor: Topic(actor, "health", m.HealthRequest, "query", m.ActorHealth, askers=("operator", "viewer"))
    for actor in NAMES
}
"""Every actor answers ``<actor>/health`` with how it is (`llmdrone status`); not traced."""
EVERY_LOG = Topic("*", "log", m.LogMessage)
"""Every running actor's log, instances' too: to subscribe to, never to publish on."""


def own(topics: dict[str, Topic], actor: str) -> Topic | None:
    """A running actor's own topic of LOGS, TRACES or HEALTH: under its name, which for an
    instance (camera-oblique) is not its kind's; None for a name not of the registry."""
    topic = topics.get(kind_of(actor))
    return topic if topic is None or topic.actor == actor else replace(topic, actor=actor)


def name_chunks(actor: str) -> list[str]:
    """The key chunks an actor of the registry runs under: its name and, when it may run more
    than once, the wildcard of its instances' names."""
    return [actor, f"{actor}-$*"] if actor in MANY else [actor]


def every_instance(topic: Topic, site: str) -> list[str]:
    """The keys of one of LOGS, TRACES or HEALTH for the actor it is of and, when that actor
    may run more than once, for each of its instances."""
    return [f"{ROOT}/{site}/{chunk}/{topic.name}" for chunk in name_chunks(topic.actor)]


TOPICS: tuple[Topic, ...] = (
    CAMERA_FRAME,
    CAMERA_INFO,
    PLANNER_BUILD,
    PLANNER_PLAN,
    PLANNER_PROGRESS,
    PLANNER_RESULT,
    PLANNER_LLM,
    PLANNER_STATUS,
    COORDSYNC_PLACE,
    DRONE_PLACE,
    DRONE_EVENT,
    VISION_OBSERVATION,
    VISION_PAD,
    VISION_PICKUP,
    VISION_OVERLAY,
    VISION_SCENE,
    DRONE_STATE,
    DRONE_REFILL,
    DRONE_STOP,
    SIM_TRUTH,
    SIM_REFILL,
    *LOGS.values(),
    *TRACES.values(),
    *HEALTH.values(),
)


def everything(site: str = "*") -> str:
    """The key expression that matches every message of a site (all sites by default)."""
    return f"{ROOT}/{site}/**"


def liveliness(actor: str, site: str = DEFAULT_SITE) -> str:
    return f"{ROOT}/{site}/{actor}/alive"


def split(key: str) -> tuple[str, str, str] | None:
    """``llmdrone/<site>/<actor>/<topic>`` as ``(site, actor, topic)``, or None if not ours."""
    parts = key.split("/", 3)
    if len(parts) != 4 or parts[0] != ROOT:
        return None
    return parts[1], parts[2], parts[3]


def topic_of(key: str) -> Topic | None:
    """The declared topic a concrete key belongs to, whatever its site; an instance's own
    (camera-oblique/log) belongs to its kind's."""
    parsed = split(key)
    if parsed is None:
        return None
    _, actor, name = parsed
    return _BY_ACTOR_AND_NAME.get((kind_of(actor), name))


_BY_ACTOR_AND_NAME = {(t.actor, t.name): t for t in TOPICS}
