"""The actor runtime over real Zenoh sessions on loopback."""

import queue
import subprocess
import sys
import threading
import time

import msgspec
import pytest
import zenoh

from llmdrone.actors.runtime import QueryError
from llmdrone.schemas import codec, keys
from llmdrone.schemas import messages as m
from tests.conftest import ROUTE_TIMEOUT_S, actor, wait_heard, wait_served, wait_until

pytestmark = pytest.mark.integration

PROGRESS = m.BuildProgress(
    build_id="b", stamp_ns=1, phase="placing", placed=0, planned=1, misplaced=0, replans=0, elapsed_s=0.0
)


def test_typed_publish_and_subscribe(router, site):
    got: queue.Queue[m.Message] = queue.Queue()
    with actor("planner", router, site) as pub, actor("vision", router, site) as sub:
        sub.subscribe(keys.PLANNER_PROGRESS, got.put)
        wait_heard(pub, keys.PLANNER_PROGRESS.key(site))
        pub.publish(keys.PLANNER_PROGRESS, PROGRESS)
        assert got.get(timeout=ROUTE_TIMEOUT_S) == PROGRESS


def test_topics_arrive_in_order_on_one_subscription(router, site):
    got: list[str] = []
    topics = (keys.PLANNER_PLAN, keys.PLANNER_PROGRESS)
    plan = m.Plan(build_id="b", revision=0, title="t", grid=3, new=[(0, 0)], existing_used=[])
    with actor("planner", router, site) as pub, actor("cli", router, site) as sub:
        sub.subscribe(topics, lambda msg: got.append(type(msg).__name__))
        for topic in topics:
            wait_heard(pub, topic.key(site))
        for _ in range(50):
            pub.publish(keys.PLANNER_PLAN, plan)
            pub.publish(keys.PLANNER_PROGRESS, PROGRESS)
        assert wait_until(lambda: len(got) == 100, ROUTE_TIMEOUT_S)
    assert got == ["Plan", "BuildProgress"] * 50


def test_ending_one_subscription_sends_nothing_to_another_that_covers_its_key(router: str, site: str) -> None:
    """A feed's stop sample travels on its own key: bench/builds.py's client, which follows a
    build on planner/* and watches planner/progress for the operator, logged "dropped a message
    on …/planner/progress: Input data was truncated" as it closed, and the live view forwarded
    that empty sample to its clients."""
    narrow, wide = keys.PLANNER_PROGRESS.key(site), f"llmdrone/{site}/planner/**"
    later = msgspec.structs.replace(PROGRESS, placed=1)
    seen: list[tuple[str, bytes]] = []
    narrowly: list[tuple[str, bytes]] = []
    stops: list[str] = []

    def plain(sample: zenoh.Sample) -> None:
        attachment = sample.attachment.to_bytes() if sample.attachment is not None else b""
        if attachment.startswith(b"llmdrone/feed-stop/"):
            stops.append(str(sample.key_expr))

    with actor("planner", router, site) as pub, actor("viewer", router, site) as sub:
        # A plain Zenoh subscriber of the same session, on the covering key: it sees the stop
        # sample that the covering feed must drop.
        underneath = sub.session.declare_subscriber(wide, plain)
        try:
            sub.subscribe_raw(wide, seen.append)
            sub.subscribe_raw(narrow, narrowly.append)
            wait_heard(pub, narrow)
            pub.publish(keys.PLANNER_PROGRESS, PROGRESS)
            assert wait_until(lambda: seen and narrowly, ROUTE_TIMEOUT_S), "both subscriptions hear"
            sub.unsubscribe_raw(narrow)
            assert wait_until(lambda: stops, 5), "the stop sample went out on a key the wide one covers"
            assert stops == [narrow]
            # What comes after the stop sample: once it is heard, the stop sample, queued before
            # it, has been through the covering feed too.
            pub.publish(keys.PLANNER_PROGRESS, later)
            assert wait_until(lambda: len(seen) >= 2, ROUTE_TIMEOUT_S), "it still hears"
        finally:
            underneath.undeclare()
    assert [payload for _, payload in seen] == [codec.encode(PROGRESS), codec.encode(later)], seen
    assert [payload for _, payload in narrowly] == [codec.encode(PROGRESS)], "the ended one hears no more"


def test_sites_do_not_hear_each_other(router, site):
    got: list[m.Message] = []
    heard: list[tuple[str, bytes]] = []
    with actor("planner", router, site + "a") as pub, actor("vision", router, site + "b") as sub:
        sub.subscribe(keys.PLANNER_PROGRESS, got.append)
        # The positive control: the same session, listening on every site, hears it.
        sub.subscribe_raw("llmdrone/*/planner/progress", heard.append)
        wait_heard(pub, keys.PLANNER_PROGRESS.key(site + "a"))
        pub.publish(keys.PLANNER_PROGRESS, PROGRESS)
        assert wait_until(lambda: heard, ROUTE_TIMEOUT_S)
        assert heard[0][0] == keys.PLANNER_PROGRESS.key(site + "a")
        assert not wait_until(lambda: got, 0.5), "site b's subscriber heard site a's progress"


def test_query_and_queryable(router, site):
    with actor("coordsync", router, site) as server, actor("planner", router, site) as client:
        server.serve(
            keys.COORDSYNC_PLACE,
            lambda r: m.PlaceResult(build_id=r.build_id, action_id=r.action_id, ok=r.cell == (1, 1)),
        )
        wait_served(client, keys.COORDSYNC_PLACE.key(site))
        request = m.PlaceRequest(build_id="b", action_id=7, cell=(1, 1))
        reply = client.query(keys.COORDSYNC_PLACE, request, timeout_s=5)
        assert reply == m.PlaceResult(build_id="b", action_id=7, ok=True)


def test_a_slow_handler_does_not_block_other_keys(router, site):
    entered, release = threading.Event(), threading.Event()
    got: queue.Queue[m.Message] = queue.Queue()
    with actor("drone", router, site) as server, actor("coordsync", router, site) as client:

        def slow(target: m.DroneTarget) -> m.PlaceResult:
            entered.set()
            release.wait(ROUTE_TIMEOUT_S)
            return m.PlaceResult(build_id="b", action_id=target.action_id, ok=True)

        server.serve(keys.DRONE_PLACE, slow)
        server.subscribe(keys.PLANNER_PROGRESS, got.put)
        wait_served(client, keys.DRONE_PLACE.key(site))
        wait_heard(client, keys.PLANNER_PROGRESS.key(site))
        result: queue.Queue[m.PlaceResult] = queue.Queue()
        target = m.DroneTarget(build_id="b", action_id=1, drop_m=(0.0, 0.0, 0.0))
        querying = threading.Thread(
            target=lambda: result.put(client.query(keys.DRONE_PLACE, target, timeout_s=ROUTE_TIMEOUT_S))
        )
        querying.start()
        assert entered.wait(ROUTE_TIMEOUT_S), "the query reaches the slow handler"
        client.publish(keys.PLANNER_PROGRESS, PROGRESS)
        assert got.get(timeout=ROUTE_TIMEOUT_S) == PROGRESS
        assert result.empty()
        release.set()
        assert result.get(timeout=ROUTE_TIMEOUT_S).ok
        querying.join()


def test_a_failing_handler_answers_with_an_error_and_keeps_serving(router, site):
    calls = []
    with actor("coordsync", router, site) as server, actor("planner", router, site) as client:

        def handler(r: m.PlaceRequest) -> m.PlaceResult:
            calls.append(r.action_id)
            if r.action_id == 1:
                raise ValueError("boom")
            return m.PlaceResult(build_id="b", action_id=r.action_id, ok=True)

        server.serve(keys.COORDSYNC_PLACE, handler)
        wait_served(client, keys.COORDSYNC_PLACE.key(site))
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

    answered = threading.Event()

    def late_coordsync() -> None:
        time.sleep(1.5)  # the actor starts late: that is what the test is about
        with actor("coordsync", router, site) as server:
            server.serve(
                keys.COORDSYNC_PLACE,
                lambda r: m.PlaceResult(build_id=r.build_id, action_id=r.action_id, ok=True),
            )
            answered.wait(ROUTE_TIMEOUT_S)

    late = threading.Thread(target=late_coordsync)
    late.start()
    try:
        with actor("planner", router, site) as client:
            start = time.monotonic()
            reply = client.query(
                keys.COORDSYNC_PLACE, m.PlaceRequest(build_id="b", action_id=1, cell=(0, 0)), timeout_s=20
            )
        assert reply.ok and time.monotonic() - start > 1.4
    finally:
        answered.set()
        late.join()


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
        wait_heard(sub, keys.LOGS["vision"].key(site))
        wait_heard(pub, keys.PLANNER_PROGRESS.key(site))
        wait_served(pub, keys.PLANNER_BUILD.key(site))
        pub.publish_bytes(keys.PLANNER_PROGRESS.key(site), b"\x93garbage")
        warning = logs.get(timeout=ROUTE_TIMEOUT_S)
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


PESTERED_ACTOR = """
import os, signal, sys, threading, time
from llmdrone.actors.runtime import Actor, zenoh_config

actor = Actor("camera", zenoh_config(connect=[sys.argv[1]]), sys.argv[2])
actor.stop_on_signals()
done = threading.Event()

def pester():
    for _ in range(500):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.001)
    done.set()

threading.Thread(target=pester).start()
stops = 0
while not done.is_set():
    # Paced by sleep() as the camera paces its frames, and re-armed after each stop, so that one
    # process meets hundreds of SIGTERMs wherever the main thread happens to be.
    if not actor.sleep(0.0001 if stops % 2 else 0):
        stops += 1
        actor._stopping.clear()
actor.close()
print(stops)
"""


@pytest.mark.timeout(120)
def test_sigterm_stops_an_actor_wherever_its_main_thread_is(router, site):
    """A full test run's camera never stopped on SIGTERM: a Python signal handler can run in the
    main thread while that thread holds the lock inside Event.wait, and a handler that set the
    Event waited on that lock forever. Sent hundreds of times, a SIGTERM meets that moment."""
    process = subprocess.Popen(
        [sys.executable, "-c", PESTERED_ACTOR, router, site],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        out, err = process.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        process.kill()
        out, err = process.communicate()
        pytest.fail(f"the actor hung under SIGTERM: {err[-2000:]}")
    assert process.returncode == 0, err[-2000:]
    assert int(out) > 0, "the SIGTERMs stopped the actor"
