"""`llmdrone status`: what each actor says of itself on <actor>/health, and the command that lists
them, against deployments started as a user starts them."""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from importlib import metadata
from pathlib import Path

import pytest
import zenoh

from llmdrone import deployment
from llmdrone.actors.runtime import Actor
from llmdrone.recorder.mcapfile import summary
from llmdrone.schemas import keys
from llmdrone.schemas import messages as m
from llmdrone.status import Place, Silent, Status, duration, judge, table
from tests.conftest import (
    ROUTE_TIMEOUT_S,
    actor,
    actor_pid,
    free_endpoint,
    free_udp_port,
    llmdrone,
    llmdrone_up,
    wait_heard,
)

WATCH_S = 60.0


def health(name: str, **fields: object) -> m.ActorHealth:
    defaults: dict[str, object] = {
        "host": "this",
        "pid": 7,
        "version": "0.1.0",
        "uptime_s": 5.0,
        "restarts": 0,
    }
    return m.ActorHealth(actor=name, **{**defaults, **fields})  # type: ignore[arg-type]


# --- the table and the verdict ---------------------------------------------------------------------


def test_the_table_is_aligned_and_names_the_silent_and_the_missing():
    now = 100 * 10**9
    problem = m.LogMessage(stamp_ns=now - 65 * 10**9, actor="drone", level="warning", text="x" * 200)
    status = Status(
        site="lab",
        via="tcp/127.0.0.1:7447",
        up=[
            health("coordsync", restarts=2, uptime_s=3725.0),
            health("drone", pid=12345, last_problem=problem),
        ],
        silent=[Silent("vision", "holds its liveliness token but did not answer within 3 s")],
        missing=[Place("gpu", "planner")],
    )
    header, columns, *rows = table(status, now).splitlines()
    assert header.startswith("site lab via tcp/127.0.0.1:7447 at ") and header.endswith(
        ": 2 up, 1 silent, 1 missing"
    )
    assert columns.split() == [
        "ACTOR",
        "HOST",
        "PID",
        "VERSION",
        "UPTIME",
        "RESTARTS",
        "LAST",
        "WARNING",
        "OR",
        "ERROR",
    ]
    at = columns.index("RESTARTS")
    assert [row[at] for row in rows] == ["2", "0", "?", "-"], "every row's restarts in one column"
    assert rows[0].split()[:6] == ["coordsync", "this", "7", "0.1.0", "1h02m", "2"]
    assert rows[1].endswith("…") and "warning 1m05s ago: xxx" in rows[1], "a long problem is cut"
    assert rows[2].startswith("vision") and "SILENT: holds its liveliness token" in rows[2]
    assert rows[3].split()[:2] == ["planner", "gpu"] and rows[3].endswith("MISSING: not up")


@pytest.mark.parametrize(
    ("seconds", "text"),
    [(0.4, "0s"), (59.9, "59s"), (65, "1m05s"), (7380, "2h03m"), (3 * 86400 + 7200, "3d02h")],
)
def test_durations_read_at_a_glance(seconds, text):
    assert duration(seconds) == text


def test_the_verdict():
    empty = Status(site="lab", via="tcp/10.0.0.5:7447", up=[], silent=[], missing=[])
    nothing = judge(empty, None, 3.0)
    assert "no actor is up on site 'lab'" in nothing and "connected to tcp/10.0.0.5:7447" in nothing
    assert judge(empty, [], 3.0) == "", "a deployment whose actors are all up is fine"
    gone = Status(site="lab", via="x", up=[health("drone")], silent=[], missing=[Place("gpu", "vision")])
    assert judge(gone, [Place("gpu", "vision"), Place("this", "drone")], 3.0) == "not up: vision on gpu"
    # A clean-clone run: coordsync held its token but had not answered yet, and the wait for the
    # deployment ended on a look that did not list it.
    mute = Status(site="lab", via="x", up=[], silent=[Silent("coordsync", "did not answer")], missing=[])
    assert judge(mute, [Place("this", "coordsync")], 3.0) == "not up: coordsync (silent: did not answer)"
    assert judge(mute, None, 3.0) == "", "without a file, a silent actor is still an actor there"


# --- each actor's answer ---------------------------------------------------------------------------


@pytest.mark.integration
def test_an_actor_says_how_it_is_and_the_question_is_not_traced(router, site, monkeypatch):
    monkeypatch.setenv("LLMDRONE_RESTARTS", "2")
    monkeypatch.setenv("LLMDRONE_HOST", "gpu")
    traces: queue.Queue[m.QueryRecord] = queue.Queue()
    with actor("vision", router, site) as vision, actor("cli", router, site) as cli:
        vision.serve(keys.VISION_SCENE, lambda r: m.SceneState(stamp_ns=r.stamp_ns, pad_found=False))
        cli.subscribe(keys.TRACES["vision"], traces.put)
        wait_heard(vision, keys.TRACES["vision"].key(site))
        first = cli.query(keys.HEALTH["vision"], m.HealthRequest(), timeout_s=ROUTE_TIMEOUT_S)
        assert (first.actor, first.host, first.pid, first.restarts) == ("vision", "gpu", os.getpid(), 2)
        assert first.last_problem is None and first.version == metadata.version("llmdrone")
        vision.log("warning", "the pad is out of view")
        vision.log("info", "ready")
        later = cli.query(keys.HEALTH["vision"], m.HealthRequest(), timeout_s=ROUTE_TIMEOUT_S)
        assert later.last_problem is not None and later.last_problem.text == "the pad is out of view"
        assert later.uptime_s > first.uptime_s
        cli.query(keys.VISION_SCENE, m.SceneRequest(stamp_ns=1), timeout_s=ROUTE_TIMEOUT_S)
        assert traces.get(timeout=ROUTE_TIMEOUT_S).key == keys.VISION_SCENE.key(site), (
            "health questions leave no trace"
        )


# --- the command against running deployments ------------------------------------------------------


def deployment_file(
    folder: Path,
    site: str,
    hosts: dict[str, list[str]],
    security: str = "open",
    options: dict[str, list[str]] | None = None,
) -> Path:
    """A deployment of hosts on loopback, each with its router on a port of its own, and the
    actors' options given. The drone flies a Crazyflie that nobody simulates, so it says so: its
    last warning."""
    lines = [f'site = "{site}"', f'security = "{security}"']
    for name, actors in hosts.items():
        port = free_endpoint().rsplit(":", 1)[1]
        lines += [
            f"[hosts.{name}]",
            'address = "127.0.0.1"',
            f"port = {port}",
            f"actors = {json.dumps(actors)}",
        ]
        given = {a: o for a, o in (options or {}).items() if a in actors}
        if "drone" in actors:
            given["drone"] = ["--uri", f"udp://127.0.0.1:{free_udp_port()}"]
        if given:
            lines.append(f"options = {{ {', '.join(f'{a} = {json.dumps(o)}' for a, o in given.items())} }}")
    path = folder / "site.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def status(file: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return llmdrone("status", "--deployment", str(file), *args, timeout=60)


def wait_for_status(file: Path, *args: str) -> dict:
    """The first look, within a minute, in which every actor of the file (or host) is up."""
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:
        done = status(file, "--json", *args)
        if done.returncode == 0:
            return json.loads(done.stdout)
        time.sleep(0.5)
    raise AssertionError(f"the deployment never came up: {done.stdout}{done.stderr}")


@contextmanager
def watching(file: Path) -> Iterator[tuple[subprocess.Popen[str], queue.Queue[dict]]]:
    """`status --watch --json` in its own process, looking every 50 ms, for 100 s at the most;
    its looks in a queue as they come. Killed at the end if it still runs."""
    command = [sys.executable, "-m", "llmdrone", "status", "--deployment", str(file), "--watch", "--json"]
    command += ["--interval", "0.05", "--count", "2000"]
    looks: queue.Queue[dict] = queue.Queue()
    with subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) as process:
        assert process.stdout is not None
        stdout = process.stdout

        def read() -> None:
            for line in stdout:
                looks.put(json.loads(line))

        reader = threading.Thread(target=read, daemon=True)
        reader.start()
        try:
            yield process, looks
        finally:
            if process.poll() is None:
                process.kill()
            process.wait()
            reader.join(10)


def first_look(looks: queue.Queue[dict], deadline: float, wanted) -> dict:
    while (left := deadline - time.monotonic()) > 0:
        look = looks.get(timeout=left)
        if wanted(look):
            return look
    raise AssertionError("no such look before the deadline")


def entry(look: dict, name: str) -> dict | None:
    return next((h for h in look["up"] if h["actor"] == name), None)


def last_problem(look: dict, name: str) -> dict | None:
    return (entry(look, name) or {}).get("last_problem")


@pytest.mark.integration
@pytest.mark.timeout(180)
def test_status_sees_a_killed_actor_go_missing_and_come_back_restarted(tmp_path, site):
    file = deployment_file(tmp_path, site, {"this": ["coordsync", "drone"]}, security="tls")
    certs = llmdrone("deploy", "certs", "--deployment", str(file), timeout=60)
    assert certs.returncode == 0, certs.stderr
    endpoint = deployment.load(file).endpoint("this")
    with llmdrone_up(endpoint, site, tmp_path / "logs", "--deployment", str(file), "--host", "this"):
        ready = wait_for_status(file)
        before = entry(ready, "coordsync")
        assert before is not None and before["host"] == "this" and before["restarts"] == 0
        assert before["pid"] == actor_pid("coordsync", site), "the pid it reports is its own"

        with watching(file) as (watcher, looks):
            deadline = time.monotonic() + WATCH_S
            first_look(looks, deadline, lambda look: entry(look, "coordsync") is not None)
            os.kill(before["pid"], signal.SIGKILL)
            killed = time.monotonic()
            gone = first_look(looks, deadline, lambda look: entry(look, "coordsync") is None)
            assert gone["missing"] == [{"host": "this", "actor": "coordsync"}], gone
            back = first_look(looks, deadline, lambda look: entry(look, "coordsync") is not None)
            after = entry(back, "coordsync")
            assert after is not None and after["restarts"] == 1 and after["pid"] != before["pid"]
            assert after["uptime_s"] < time.monotonic() - killed, "a restarted actor's uptime starts again"
            assert back["missing"] == []
            # The drone gives up on its Crazyflie a second or two after it starts.
            warned = first_look(looks, deadline, lambda look: last_problem(look, "drone"))
            problem = last_problem(warned, "drone")
            assert problem is not None and problem["level"] == "warning" and "Crazyflie" in problem["text"]
            watcher.send_signal(signal.SIGINT)
            assert watcher.wait(15) == 0, "Ctrl-C ends a watch cleanly, and the last look was fine"
            assert watcher.stderr is not None and "Traceback" not in watcher.stderr.read()

        shown = status(file)
        assert shown.returncode == 0, shown.stderr
        rows = {line.split()[0]: line for line in shown.stdout.splitlines()[2:]}
        assert rows["coordsync"].split()[1:6:4] == ["this", "1"], shown.stdout
        assert "warning" in rows["drone"] and "Crazyflie" in rows["drone"], "the drone's last warning"


@pytest.mark.integration
@pytest.mark.timeout(150)
def test_status_of_a_deployment_names_the_actor_that_is_not_up(tmp_path, site):
    file = deployment_file(tmp_path, site, {"a": ["coordsync"], "b": ["drone"]})
    endpoint = deployment.load(file).endpoint("a")
    with llmdrone_up(endpoint, site, tmp_path / "logs", "--deployment", str(file), "--host", "a"):
        ready = wait_for_status(file, "--host", "a")
        assert [h["actor"] for h in ready["up"]] == ["coordsync"]
        whole = status(file)
        assert whole.returncode == 1 and "status: not up: drone on b" in whole.stderr, whole.stderr
        (row,) = [line for line in whole.stdout.splitlines() if line.startswith("drone ")]
        assert row.split()[1] == "b" and row.endswith("MISSING: not up")
        unknown = status(file, "--host", "nope")
        assert unknown.returncode == 2 and "has no host 'nope'" in unknown.stderr


@pytest.mark.integration
def test_status_with_nothing_to_see_says_where_it_looked(router):
    nobody = llmdrone("status", "--connect", router, "--site", "nobody", "--timeout", "1", timeout=60)
    assert nobody.returncode == 1 and "Traceback" not in nobody.stderr
    assert "no actor is up on site 'nobody'" in nobody.stderr and f"connected to {router}" in nobody.stderr
    unreachable = free_endpoint()
    cut = llmdrone("status", "--connect", unreachable, "--timeout", "1", timeout=60)
    assert cut.returncode == 2 and f"cannot reach {unreachable}" in cut.stderr, cut.stderr


@pytest.mark.integration
@pytest.mark.timeout(180)
def test_a_deployment_runs_several_cameras_each_under_its_own_name(tmp_path, site):
    """Two cameras of one file, over TLS with access control: each is up under its own name (its
    token and its health answer are under it, which the access control must let it declare),
    names its frames after itself, and the recording holds both."""
    from tests.test_camera import write_video

    video = tmp_path / "clip.avi"
    write_video(video)
    stream = ["--source", str(video), "--loop", "--fps", "5"]
    actors = ["camera-top", "camera-side", "recorder"]
    file = deployment_file(
        tmp_path, site, {"this": actors}, "tls", {"camera-top": stream, "camera-side": stream}
    )
    certs = llmdrone("deploy", "certs", "--deployment", str(file), timeout=60)
    assert certs.returncode == 0, certs.stderr
    d = deployment.load(file)
    recording = tmp_path / "build.mcap"
    up = ("--deployment", str(file), "--host", "this", "--record", str(recording))
    with llmdrone_up(d.endpoint("this"), site, tmp_path / "logs", *up):
        ready = wait_for_status(file)
        assert {"camera-top", "camera-side"} <= {h["actor"] for h in ready["up"]}, ready
        config = zenoh.Config.from_json5(json.dumps(deployment.session_config(d, "this", "viewer")))
        with Actor("viewer", config, site) as viewer:
            frames: queue.Queue[m.Frame] = queue.Queue()
            viewer.subscribe(keys.CAMERA_FRAME, frames.put)
            named: set[str] = set()
            deadline = time.monotonic() + 60
            while named != {"top", "side"} and time.monotonic() < deadline:
                named.add(frames.get(timeout=max(deadline - time.monotonic(), 0.1)).camera)
            assert named == {"top", "side"}
    recorded = summary(recording)
    assert (
        recorded.get(f"/{site}/camera/top/image", 0) > 0 and recorded.get(f"/{site}/camera/side/image", 0) > 0
    )
