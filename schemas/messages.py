"""Every message on the bus. This module and keys.py are the only contract between actors.

Units are in the field names: ``_m`` metres, ``_ns`` nanoseconds since the Unix epoch, ``_s``
seconds, ``_px`` pixels. Grid cells are ``(x, y)`` integer pairs with ``(0, 0)`` at the bottom left
of the pad, ``x`` growing to the right and ``y`` growing up.
"""

from __future__ import annotations

from enum import StrEnum
from typing import Literal

import msgspec

Cell = tuple[int, int]
"""A pad cell ``(x, y)``: column from the left, row from the bottom."""

Vec3 = tuple[float, float, float]
"""A point in the world frame, metres. ``z`` is up; the pad's bottom-left corner is at the origin."""


class Message(msgspec.Struct, frozen=True, tag=True, kw_only=True, forbid_unknown_fields=True):
    """Base of every bus message: frozen, tagged with its class name, strict on decode."""


# --- camera ----------------------------------------------------------------------------------------


class Frame(Message, frozen=True):
    """One encoded camera image."""

    stamp_ns: int
    camera: str
    seq: int
    format: Literal["jpeg", "png"]
    width_px: int
    height_px: int
    data: memoryview
    """The encoded image. Decoding gives a view into the received payload, not a copy."""


class Intrinsics(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Pinhole intrinsics at an image size. Distortion follows OpenCV's (k1, k2, p1, p2, k3)
    order. A camera's calibration file holds them too (actors/camera/calibration.py)."""

    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    distortion: list[float] = msgspec.field(default_factory=list)


class CameraInfo(Message, Intrinsics, frozen=True):
    """A camera's intrinsics, as it publishes them beside its frames."""

    stamp_ns: int
    camera: str


# --- planner ---------------------------------------------------------------------------------------


class DesignRequest(Message, frozen=True):
    """Ask the planner to plan and build a design. Sent as a query; answered by BuildAccepted."""

    build_id: str
    text: str
    grid: int
    """Cells per side of the square build area; 0 for the whole pad of the running system."""
    planner: str = "offline"
    replanning: bool = True
    """False: the build places the first plan's cells whatever lands where (`--no-replan`)."""
    best_effort: bool = False
    """True: the offline planner builds what it read of a request it read only in part, instead
    of refusing it (`--best-effort`)."""


class StatusRequest(Message, frozen=True):
    """What does the planner know of a build? Answered by BuildStatus."""

    build_id: str


class BuildStatus(Message, frozen=True):
    build_id: str
    state: Literal["running", "done", "failed", "unknown"]
    grid: int = 0
    """The pad of the planner's system."""
    result: BuildResult | None = None


class BuildAccepted(Message, frozen=True):
    build_id: str
    ok: bool
    error: str = ""
    grid: int = 0
    """The build area the planner builds on."""


class Plan(Message, frozen=True):
    """A design laid out on the pad: the blocks the structure should end with, and the build order."""

    build_id: str
    revision: int
    """0 for the first plan, then one more for each replan."""
    title: str
    grid: int
    new: list[Cell]
    """Cells still to place, in execution order."""
    existing_used: list[Cell]
    """Blocks already on the pad that the design keeps."""
    occupied: list[Cell] = msgspec.field(default_factory=list)
    """Every block on the pad when the plan was made, kept or not."""
    reasoning: str = ""
    cause: str = ""
    """Why this plan was made: empty for the first plan, the misplacement for a replan."""
    planner: str = "offline"

    @property
    def target(self) -> list[Cell]:
        """Every cell of the finished design."""
        return sorted({*self.existing_used, *self.new})


class BuildProgress(Message, frozen=True):
    build_id: str
    stamp_ns: int
    phase: Literal["planning", "placing", "verifying", "replanning", "paused", "resuming", "done", "failed"]
    placed: int
    planned: int
    misplaced: int
    replans: int
    elapsed_s: float
    text: str = ""


class BuildResult(Message, frozen=True):
    build_id: str
    ok: bool
    request: str
    grid: int
    first_target: list[Cell]
    final_target: list[Cell]
    final_cells: list[Cell]
    placed: int
    misplaced: int
    replans: int
    iou_first: float
    iou_final: float
    elapsed_s: float
    error: str = ""
    planner_calls: int = 0
    plan_failures: dict[str, int] = msgspec.field(default_factory=dict)
    """Invalid answers by kind (unparseable, out_of_bounds, ...), each followed by a reprompt."""
    plan_repairs: dict[str, int] = msgspec.field(default_factory=dict)
    planner_attempts: int = 0
    """HTTP requests to the model, failed ones included."""
    input_tokens: int = 0
    output_tokens: int = 0
    cache_read_tokens: int = 0
    cache_write_tokens: int = 0
    cost_usd: float = 0.0
    replanning: bool = True
    """False when the build was asked not to replan: then final_target is the first plan's."""
    final_pad: list[CellState] = msgspec.field(default_factory=list)
    """What the build believes is on the pad at its end, cell by cell with its height."""
    final_check: str = ""
    """What the final whole-pad check compared and found, in words; a build is ok only when
    vision's view of the whole pad agreed with final_pad."""


class LlmExchange(Message, frozen=True):
    """One prompt and answer between the planner and a model. The replay planner answers from
    these. API keys are never part of it."""

    build_id: str
    stamp_ns: int
    backend: str
    model: str
    system_sha256: str
    """The system prompt is fixed; its hash tells which version of it was used."""
    prompt: str
    """The user message: design request, scene, and any replan or repair notes."""
    answer: str
    """The model's text, or the arguments of its tool call as JSON."""
    input_tokens: int = 0
    """Input tokens charged at the full rate: without those read from or written to the cache."""
    output_tokens: int = 0
    latency_s: float = 0.0
    """Of the attempt that answered; back-off waits and failed attempts are not in it."""
    cache_read_tokens: int = 0
    cache_write_tokens: int = 0
    attempts: int = 1
    """HTTP requests this answer took, failed ones included."""
    stop: str = "end"
    """end, truncated (cut off at the token limit), refused, or overflow (context window full)."""
    max_tokens: int = 0
    """The answer's token limit."""


# --- placing ---------------------------------------------------------------------------------------


class PlaceRequest(Message, frozen=True):
    """Planner to coordsync: put one block on a cell. Sent as a query; answered by PlaceResult.
    (build_id, action_id) is the action's idempotency key: the drone flies each key once, and
    answers a repeat from its record."""

    build_id: str
    action_id: int
    cell: Cell


class DroneTarget(Message, frozen=True):
    """Coordsync to drone: pick a block from supply and drop it at a world point."""

    build_id: str
    action_id: int
    drop_m: Vec3
    drop_yaw_deg: float = 0.0
    """The cell's heading in the world, the pad's turn about z: the drone turns its block to it
    before coming down, so that the block's sides meet the cell's."""


class Failure(StrEnum):
    """Why an action or a query failed, for whoever asked to act on; never its message's words,
    which are for people. On the wire, its value."""

    NONE = ""
    UNREACHABLE = "unreachable"
    """An actor on the way did not answer, or went away: nothing was done; ask again once it is
    back."""
    LINK_LOST = "link_lost"
    """The link to the vehicle dropped, or its watchdog stopped it after a lost link: the same
    action may fly again once the link is back."""
    IN_THE_WAY = "in_the_way"
    """The block met something over its cell (a misplaced neighbour, a block left leaning); the
    drone left it in the tray."""
    BATTERY = "battery"
    """The drone waits on the ground for a fresh battery; then the same action may fly."""
    SUPPLY = "supply"
    """Every supply slot is used; the drone waits for a refill, then the same action may fly."""
    NO_BLOCK = "no_block"
    """The magnet caught no block from the supply."""
    FENCED = "fenced"
    """The point is outside the flight volume, or the vehicle left it."""
    NOT_SETTLED = "not_settled"
    """The drone did not settle over its target within the arrival tolerance (a gust, a poor
    estimate): it did not come down there, and left any block it held in the tray. The same
    action may fly again."""
    FLIGHT_FAULT = "flight_fault"
    """The flight could not go on: positioning lost, an operator's stop, no settling over the
    target; the vehicle landed."""
    PREFLIGHT = "preflight"
    """The vehicle answers but must not fly: locked, no positioning."""
    REFUSED = "refused"
    """The request is not one the actor can carry out as it stands: a cell off the pad, no pad
    pose yet, an error in its handling."""


class PlaceResult(Message, frozen=True):
    build_id: str
    action_id: int
    ok: bool
    error: str = ""
    failure: Failure = Failure.NONE
    from_record: bool = False
    """Answered from the drone's flight record: the action was flown before, nothing flew now."""


class DroneEvent(Message, frozen=True):
    """A step of a pickup and drop-off. Vision frames its before and after images on these."""

    build_id: str
    action_id: int
    stamp_ns: int
    phase: Literal["picked", "released", "clear"]
    """picked: block held, drone still at supply. released: block let go over the target.
    clear: drone back at supply, the pad unobstructed."""
    position_m: Vec3


class DroneState(Message, frozen=True):
    """What the vehicle reports of itself, streamed by the drone actor from its log blocks."""

    stamp_ns: int
    uri: str
    connected: bool
    position_m: Vec3 = (0.0, 0.0, 0.0)
    """The vehicle's own estimate (Lighthouse), not ground truth."""
    yaw_deg: float = 0.0
    battery_v: float = 0.0
    battery_low: bool = False
    flying: bool = False
    link_latency_ms: float = 0.0
    """Round trip of cflib's link echo; 0 before the first one."""


class SupplyRefill(Message, frozen=True):
    """Operator to the drone (and the sim): every pickup slot of the supply holds a block again."""


class SupplyState(Message, frozen=True):
    slots: int
    next_slot: int
    left: int


class EmergencyStop(Message, frozen=True):
    """Operator to the drone: stop the vehicle's motors now (`llmdrone drone stop`)."""

    reason: str = ""


class EmergencyStopped(Message, frozen=True):
    stopped: bool
    detail: str
    """What the drone did, or why it could not."""


# --- vision ----------------------------------------------------------------------------------------


class Pose(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A rigid transform: a point p of the child frame is rotation * p + translation in the parent."""

    translation_m: Vec3
    rotation_xyzw: tuple[float, float, float, float]


class PadPose(Message, frozen=True):
    """Where the pad is: the pad frame (its first cell's bottom-left corner, x along the columns,
    y along the rows, z up) in the world frame of the drone's positioning."""

    stamp_ns: int
    camera: str
    method: Literal["apriltag", "hardcoded"]
    pad_to_world: Pose
    pad_to_camera: Pose | None = None
    """From the pad's tags, for the AprilTag method."""
    tags_seen: list[int] = msgspec.field(default_factory=list)
    reprojection_px: float = 0.0
    """RMS distance between the tags' corners seen and those the pose projects."""


class PickupObservation(Message, frozen=True):
    """What vision saw at the supply when the drone said it had picked a block."""

    build_id: str
    action_id: int
    stamp_ns: int
    picked: bool | None
    """Whether a block rose from the supply: None when vision could not tell (no frames, no pad)."""
    lift_px: float = 0.0
    """The summed upward displacement of the tracked features, frame t to frame t + 3."""
    reason: str = ""


class Observation(Message, frozen=True):
    """What vision saw change on the pad across one drop-off."""

    build_id: str
    action_id: int
    stamp_ns: int
    pad_found: bool
    cell: Cell | None
    """The cell the new block landed in, or None when no change was found."""
    changed_px: int
    """Area of the changed region in the camera's image."""
    tags_seen: list[int] = msgspec.field(default_factory=list)
    level: int = 0
    """0 when the block sits on the pad, 1 when it came to rest on top of another, and so on."""
    block_px: int = 0
    """The image area of one block resting in that cell at that level; 0 when not known."""
    disturbed: bool = False
    """The change is much larger than the block's own image: the drop-off moved a block that was
    already there, or left blocks leaning on each other, which a view from above cannot tell from
    a block seated in its cell."""
    blocks_before: int = -1
    """How many blocks the detector counted on the pad before the drop-off; -1 when it did not run."""
    blocks_after: int = -1
    reason: str = ""
    """Why no cell was found, when none was."""


class Outline(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A closed polygon in image pixels, with a label drawn at its first point."""

    points_px: list[tuple[float, float]]
    label: str = ""


class VisionOverlay(Message, frozen=True):
    """What vision found in one camera frame, to draw over it: the pad's tags, the detector's
    boxes, the tracked features, the change a drop-off made."""

    stamp_ns: int
    """The frame's stamp, so that a viewer draws it over that frame."""
    camera: str
    kind: Literal["pad", "supply", "features", "drop-off"]
    outlines: list[Outline] = msgspec.field(default_factory=list)
    points_px: list[tuple[float, float]] = msgspec.field(default_factory=list)


class CellState(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    cell: Cell
    height: int
    """Blocks stacked in the cell: 1 for a single block."""
    confidence: float = 1.0
    """0 to 1."""


class SceneRequest(Message, frozen=True):
    """Planner to vision: what is on the whole pad now? Answered by SceneState. With expect,
    also: does the pad look as it would with exactly these blocks on it?"""

    stamp_ns: int
    expect: list[CellState] | None = None
    """What the asker believes is on the pad, cell by cell with its height."""


DoubtKind = Literal["missing", "extra", "unbelieved", "height", "cannot_tell", "unknown"]


class CellDoubt(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A cell where the image and a belief about the pad disagree."""

    cell: Cell
    believed: int
    """Blocks the belief has in the cell."""
    seen: int
    """Blocks the image shows there."""
    why: str = ""
    """What in the image says so, in words."""
    kind: DoubtKind = "unknown"
    """What disagrees: "missing", a believed block not there; "extra", a block not believed;
    "unbelieved", a block in a cell believed empty; "height", a stack of another height fits
    better; "cannot_tell", this view cannot tell the belief from seen (a stack's top explains
    next to nothing that one block fewer would not), which another camera may settle;
    "unknown" in answers recorded before doubts had kinds."""


class SceneState(Message, frozen=True):
    """Every cell vision sees a block in, from one frame taken after the request."""

    stamp_ns: int
    pad_found: bool
    cells: list[Cell] = msgspec.field(default_factory=list)
    occupancy: list[CellState] = msgspec.field(default_factory=list)
    """The occupied cells with their heights; cells holds the same cells, without them."""
    reason: str = ""
    """Why the pad was not found, when it was not."""
    doubts: list[CellDoubt] | None = None
    """Where the image disagrees with the request's expect, cell by cell: empty when it agrees;
    None when nothing was expected."""
    views: list[str] = msgspec.field(default_factory=list)
    """The cameras whose frames judged the expect: the one vision follows first, then every other
    that could (verify.settle fuses their judgements)."""
    settled: list[CellDoubt] = msgspec.field(default_factory=list)
    """Doubts of the first view that another camera's view settled: it saw the cell as believed."""


# --- sim ground truth (never read by vision) --------------------------------------------------------


class BlockTruth(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    position_m: Vec3
    orientation_xyzw: tuple[float, float, float, float]
    cell: Cell | None
    """The cell it rests in on the pad; None while it is in the supply, held, or off the grid."""
    level: int
    """0 on the pad, 1 on top of another block, and so on."""
    held: bool


class SimTruth(Message, frozen=True):
    stamp_ns: int
    blocks_on_pad: list[Cell]
    drone_m: Vec3
    carrying: bool
    blocks: list[BlockTruth] = msgspec.field(default_factory=list)
    drones_m: list[Vec3] = msgspec.field(default_factory=list)
    """Every drone's true position; drone_m is the first's."""
    supply_left: int = 0


# --- every actor -----------------------------------------------------------------------------------


class LogMessage(Message, frozen=True):
    stamp_ns: int
    actor: str
    level: Literal["debug", "info", "warning", "error"]
    text: str
    fields: dict[str, str] = msgspec.field(default_factory=dict)


class QueryRecord(Message, frozen=True):
    """A query an actor answered, mirrored on ``<actor>/trace`` so that recordings hold every
    command with its reply. Request and reply are the messages as JSON."""

    stamp_ns: int
    key: str
    request: str
    reply: str = ""
    error: str = ""
    duration_s: float = 0.0


class HealthRequest(Message, frozen=True):
    """How is an actor? Answered by ActorHealth on ``<actor>/health`` (`llmdrone status`)."""


class ActorHealth(Message, frozen=True):
    """One actor process as it sees itself."""

    actor: str
    host: str
    """The deployment file's name of its host, or the machine's hostname without one."""
    pid: int
    version: str
    """The llmdrone package's version."""
    uptime_s: float
    """Since this process joined the bus: a restarted actor starts again from 0."""
    restarts: int
    """How often the supervisor restarted this actor before this process; 0 when run by hand."""
    last_problem: LogMessage | None = None
    """The actor's last warning or error."""


ALL_TYPES: tuple[type[Message], ...] = tuple(Message.__subclasses__())
