"""The actor runtime over real Zenoh sessions on loopback."""

import queue
import threading
import time

import pytest

from llmdrone.actors.runtime import QueryError
from llmdrone.schemas import keys
from llmdrone.schemas import messages as m
from tests.conftest import actor, wait_until

pytestmark = pytest.mark.integration

PROGRESS = m.BuildProgress(
    build_id="b", stamp_ns=1, phase="placing", placed=0, planned=1, misplaced=0, replans=0, elapsed_s=0.0
)


def test_typed_publish_and_subscribe(router, site):
    got: queue.Queue[m.Message] = queue.Queue()
    with actor("planner", router, site) as pub, actor("vision", router, site) as sub:
        sub.subscribe(keys.PLANNER_PROGRESS, got.put)
        time.sleep(0.5)
        pub.publish(keys.PLANNER_PROGRESS, PROGRESS)
        assert got.get(timeout=5) == PROGRESS


def test_topics_arrive_in_order_on_one_subscription(router, site):
    got: list[str] = []
    topics = (keys.PLANNER_PLAN, keys.PLANNER_PROGRESS)
    plan = m.Plan(build_id="b", revision=0, title="t", grid=3, new=[(0, 0)], existing_used=[])
    with actor("planner", router, site) as pub, actor("cli", router, site) as sub:
        sub.subscribe(topics, lambda msg: got.append(type(msg).__name__))
        time.sleep(0.5)
        for _ in range(50):
            pub.publish(keys.PLANNER_PLAN, plan)
            pub.publish(keys.PLANNER_PROGRESS, PROGRESS)
        assert wait_until(lambda: len(got) == 100)
    assert got == ["Plan", "BuildProgress"] * 50


def test_sites_do_not_hear_each_other(router, site):
    got: list[m.Message] = []
    with actor("planner", router, site + "a") as pub, actor("vision", router, site + "b") as sub:
        sub.subscribe(keys.PLANNER_PROGRESS, got.append)
        time.sleep(0.5)
        pub.publish(keys.PLANNER_PROGRESS, PROGRESS)
        time.sleep(0.5)
    assert got == []


def test_query_and_queryable(router, site):
    with actor("coordsync", router, site) as server, actor("planner", router, site) as client:
        server.serve(
            keys.COORDSYNC_PLACE,
            lambda r: m.PlaceResult(build_id=r.build_id, action_id=r.action_id, ok=r.cell == (1, 1)),
        )
        time.sleep(0.5)
        request = m.PlaceRequest(build_id="b", action_id=7, cell=(1, 1))
        reply = client.query(keys.COORDSYNC_PLACE, request, timeout_s=5)
        assert reply == m.PlaceResult(build_id="b", action_id=7, ok=True)


def test_a_slow_handler_does_not_block_other_keys(router, site):
    release = threading.Event()
    got: queue.Queue[m.Message] = queue.Queue()
    with actor("drone", router, site) as server, actor("coordsync", router, site) as client:

        def slow(target: m.DroneTarget) -> m.PlaceResult:
            release.wait(10)
            return m.PlaceResult(build_id="b", action_id=target.action_id, ok=True)

        server.serve(keys.DRONE_PLACE, slow)
        server.subscribe(keys.PLANNER_PROGRESS, got.put)
        time.sleep(0.5)
        result: queue.Queue[m.PlaceResult] = queue.Queue()
        target = m.DroneTarget(build_id="b", action_id=1, drop_m=(0.0, 0.0, 0.0))
        threading.Thread(
            target=lambda: result.put(client.query(keys.DRONE_PLACE, target, timeout_s=10))
        ).start()
        time.sleep(0.3)
        client.publish(keys.PLANNER_PROGRESS, PROGRESS)
        assert got.get(timeout=5) == PROGRESS
        assert result.empty()
        release.set()
        assert result.get(timeout=5).ok


def test_a_failing_handler_answers_with_an_error_and_keeps_serving(router, site):
    calls = []
    with actor("coordsync", router, site) as server, actor("planner", router, site) as client:

        def handler(r: m.PlaceRequest) -> m.PlaceResult:
            calls.append(r.action_id)
            if r.action_id == 1:
                raise ValueError("boom")
            return m.PlaceResult(build_id="b", action_id=r.action_id, ok=True)

        server.serve(keys.COORDSYNC_PLACE, handler)
        time.sleep(0.5)
        with pytest.raises(QueryError, match="boom"):
            client.query(
                keys.COORDSYNC_PLACE, m.PlaceRequest(build_id="b", action_id=1, cell=(0, 0)), timeout_s=5
            )
        ok = client.query(
            keys.COORDSYNC_PLACE, m.PlaceRequest(build_id="b", action_id=2, cell=(0, 0)), timeout_s=5
        )
        assert ok.ok and calls == [1, 2]


def test_a_query_nobody_answers_says_what_it_waited_for(router, site):
    with actor("planner", router, site) as client:
        start = time.monotonic()
        with pytest.raises(QueryError, match=r"no coordsync actor is running on site .* \(waited 1\.\d s"):
            client.query(
                keys.COORDSYNC_PLACE, m.PlaceRequest(build_id="b", action_id=1, cell=(0, 0)), timeout_s=1
            )
        assert time.monotonic() - start < 5


def test_a_query_waits_for_an_actor_that_is_still_starting(router, site):
    import threading

    def late_coordsync() -> None:
        time.sleep(1.5)
        with actor("coordsync", router, site) as server:
            server.serve(
                keys.COORDSYNC_PLACE,
                lambda r: m.PlaceResult(build_id=r.build_id, action_id=r.action_id, ok=True),
            )
            time.sleep(5)

    threading.Thread(target=late_coordsync, daemon=True).start()
    with actor("planner", router, site) as client:
        start = time.monotonic()
        reply = client.query(
            keys.COORDSYNC_PLACE, m.PlaceRequest(build_id="b", action_id=1, cell=(0, 0)), timeout_s=20
        )
    assert reply.ok and 1.4 < time.monotonic() - start < 10


def test_garbage_is_logged_and_dropped_and_the_actor_keeps_running(router, site):
    got: queue.Queue[m.Message] = queue.Queue()
    logs: queue.Queue[m.LogMessage] = queue.Queue()
    with (
        actor("vision", router, site) as sub,
        actor("planner", router, site) as pub,
        actor("recorder", router, site) as watcher,
    ):
        sub.subscribe(keys.PLANNER_PROGRESS, got.put)
        sub.serve(keys.PLANNER_BUILD, lambda r: m.BuildAccepted(build_id=r.build_id, ok=True))
        watcher.subscribe(keys.LOGS["vision"], logs.put)
        time.sleep(0.5)
        pub.publish_bytes(keys.PLANNER_PROGRESS.key(site), b"\x93garbage")
        warning = logs.get(timeout=5)
        assert warning.level == "warning" and keys.PLANNER_PROGRESS.key(site) in warning.text
        (reply,) = list(pub.session.get(keys.PLANNER_BUILD.key(site), payload=b"junk", timeout=5))
        assert reply.ok is None, "garbage gets an error reply, not an answer"
        assert "not a valid DesignRequest" in reply.err.payload.to_bytes().decode()
        pub.publish(keys.PLANNER_PROGRESS, PROGRESS)
        assert got.get(timeout=5) == PROGRESS
        assert got.empty()


def test_liveliness_shows_actors_appear_and_go(router, site):
    with actor("planner", router, site) as watcher:
        with actor("vision", router, site):
            assert wait_until(lambda: watcher.alive("vision"))
            assert watcher.wait_for(["vision", "planner"], 5) == []
        assert wait_until(lambda: not watcher.alive("vision"))
        assert watcher.wait_for(["sim"], 0.3) == ["sim"]
