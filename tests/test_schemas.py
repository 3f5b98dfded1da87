import json

import msgspec
import pytest

from llmdrone.schemas import codec, keys
from llmdrone.schemas import messages as m

SAMPLES: list[m.Message] = [
    m.Frame(
        stamp_ns=1, camera="c", seq=2, format="jpeg", width_px=4, height_px=3, data=memoryview(b"\xff\xd8")
    ),
    m.CameraInfo(
        stamp_ns=1,
        camera="c",
        width_px=640,
        height_px=480,
        fx_px=500.0,
        fy_px=500.0,
        cx_px=320.0,
        cy_px=240.0,
        distortion=[0.1, 0.0, 0.0, 0.0, 0.0],
    ),
    m.DesignRequest(build_id="b", text="a heart", grid=10, planner="offline"),
    m.BuildAccepted(build_id="b", ok=False, error="busy"),
    m.Plan(
        build_id="b",
        revision=1,
        title="t",
        grid=5,
        new=[(1, 2)],
        existing_used=[(0, 0)],
        occupied=[(0, 0), (4, 4)],
        reasoning="r",
        cause="c",
    ),
    m.BuildProgress(
        build_id="b",
        stamp_ns=5,
        phase="placing",
        placed=1,
        planned=4,
        misplaced=0,
        replans=0,
        elapsed_s=1.5,
        text="x",
    ),
    m.BuildResult(
        build_id="b",
        ok=True,
        request="r",
        grid=5,
        first_target=[(0, 0)],
        final_target=[(0, 1)],
        final_cells=[(0, 1)],
        placed=1,
        misplaced=1,
        replans=1,
        iou_first=0.0,
        iou_final=1.0,
        elapsed_s=3.0,
    ),
    m.LlmExchange(
        build_id="b",
        stamp_ns=1,
        backend="anthropic",
        model="m",
        system_sha256="ab",
        prompt="p",
        answer="{}",
        input_tokens=3,
        output_tokens=4,
        latency_s=0.5,
    ),
    m.PlaceRequest(build_id="b", action_id=3, cell=(2, 2)),
    m.DroneTarget(build_id="b", action_id=3, drop_m=(0.1, 0.2, 0.0)),
    m.PlaceResult(build_id="b", action_id=3, ok=True),
    m.DroneEvent(build_id="b", action_id=3, stamp_ns=9, phase="clear", position_m=(0.0, 0.0, 0.3)),
    m.DroneState(
        stamp_ns=1, uri="udp://127.0.0.1:19850", connected=True, position_m=(0.1, 0.2, 0.3), battery_v=3.9
    ),
    m.SupplyRefill(),
    m.EmergencyStop(reason="llmdrone drone stop"),
    m.EmergencyStopped(stopped=True, detail="the motors are stopped"),
    m.SupplyState(slots=15, next_slot=0, left=15),
    m.Observation(build_id="b", action_id=3, stamp_ns=9, pad_found=True, cell=None, changed_px=0),
    m.SimTruth(
        stamp_ns=1,
        blocks_on_pad=[(1, 1)],
        drone_m=(0.0, 0.0, 0.3),
        carrying=False,
        blocks=[
            m.BlockTruth(
                position_m=(0.03, 0.03, 0.008),
                orientation_xyzw=(0, 0, 0, 1),
                cell=(1, 1),
                level=0,
                held=False,
            )
        ],
    ),
    m.LogMessage(stamp_ns=1, actor="vision", level="warning", text="t", fields={"k": "v"}),
    m.StatusRequest(build_id="b"),
    m.BuildStatus(build_id="b", state="unknown", grid=10),
    m.SceneRequest(stamp_ns=1),
    m.SceneState(
        stamp_ns=2,
        pad_found=True,
        cells=[(1, 2)],
        occupancy=[m.CellState(cell=(1, 2), height=2, confidence=0.9)],
    ),
    m.PadPose(
        stamp_ns=3,
        camera="sim",
        method="apriltag",
        pad_to_world=m.Pose(translation_m=(0.1, 0.2, 0.0), rotation_xyzw=(0.0, 0.0, 0.38, 0.92)),
        tags_seen=[0, 1, 2, 3, 4],
    ),
    m.PickupObservation(build_id="b", action_id=1, stamp_ns=4, picked=True, lift_px=42.0),
    m.VisionOverlay(
        stamp_ns=5,
        camera="sim",
        kind="pad",
        outlines=[m.Outline(points_px=[(1.0, 2.0), (3.0, 2.0), (3.0, 4.0)], label="tag 0")],
        points_px=[(5.0, 6.0)],
    ),
    m.QueryRecord(stamp_ns=3, key="llmdrone/lab/coordsync/place", request="{}", reply="{}", duration_s=0.5),
    m.HealthRequest(),
    m.ActorHealth(
        actor="drone",
        host="lab-1",
        pid=42,
        version="0.1.0",
        uptime_s=12.5,
        restarts=1,
        last_problem=m.LogMessage(stamp_ns=2, actor="drone", level="error", text="link lost"),
    ),
]


def test_samples_cover_every_type():
    assert {type(s) for s in SAMPLES} == set(m.ALL_TYPES)


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda s: type(s).__name__)
def test_msgpack_and_json_round_trip(msg):
    assert codec.decode(codec.encode(msg), type(msg)) == msg
    assert codec.from_json(codec.to_json(msg), type(msg)) == msg


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda s: type(s).__name__)
def test_messages_are_frozen_and_tagged(msg):
    with pytest.raises(AttributeError):
        msg.stamp_ns = 0
    assert msgspec.msgpack.decode(codec.encode(msg))["type"] == type(msg).__name__


@pytest.mark.parametrize("type_", m.ALL_TYPES, ids=lambda t: t.__name__)
def test_every_type_has_a_json_schema(type_):
    schema = codec.json_schema(type_)
    assert schema["$ref"] == f"#/$defs/{type_.__name__}"
    json.dumps(schema)


def test_decoding_the_wrong_type_fails_clearly():
    data = codec.encode(SAMPLES[0])
    with pytest.raises(codec.DecodeError, match="not a valid Plan"):
        codec.decode(data, m.Plan)


@pytest.mark.parametrize("garbage", [b"", b"\x00\x01garbage", b"\xc1", codec.to_json(SAMPLES[2])])
def test_garbage_raises_decode_error(garbage):
    with pytest.raises(codec.DecodeError):
        codec.decode(garbage, m.DesignRequest)


def test_unknown_fields_are_refused():
    raw = msgspec.msgpack.encode({"type": "PlaceResult", "build_id": "b", "action_id": 1, "ok": True, "x": 1})
    with pytest.raises(codec.DecodeError):
        codec.decode(raw, m.PlaceResult)


def test_plan_target_is_existing_plus_new():
    plan = SAMPLES[4]
    assert isinstance(plan, m.Plan)
    assert plan.target == [(0, 0), (1, 2)]


def test_keys_follow_the_pattern_and_are_unique():
    seen = set()
    for topic in keys.TOPICS:
        key = topic.key("lab")
        assert key.startswith("llmdrone/lab/") and key not in seen
        seen.add(key)
        assert keys.split(key) == ("lab", topic.actor, topic.name)
        assert keys.topic_of(key) is topic
        if topic.kind == "query":
            assert topic.reply is not None


def test_foreign_keys_are_not_ours():
    assert keys.split("other/lab/x/y") is None
    assert keys.topic_of("llmdrone/lab/vision/nope") is None
    assert keys.everything("lab") == "llmdrone/lab/**"
    assert keys.liveliness("sim", "lab") == "llmdrone/lab/sim/alive"
