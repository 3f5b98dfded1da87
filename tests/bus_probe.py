"""Run inside a test host: open a session as one identity of a deployment and try one thing.
Prints one JSON line with what happened. `python tests/bus_probe.py FILE HOST IDENTITY ACTION`.

Actions: connect; build (ask the planner for a build); fly (a goto on the sim's vehicle);
forge (publish an observation, again and again, while a viewer session listens for it, until it
is seen or WAIT_S has passed); listen (whether messages of the site reach it: wait for the first,
up to WAIT_S); truth (the blocks on the sim's pad, its ground truth).

Each waits on what it can observe, bounded by WAIT_S: on a loaded machine a subscription takes
seconds to reach the routers of the other hosts (one run under load saw no message in a fixed
3 s window).
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from pathlib import Path

import zenoh

from llmdrone import deployment
from llmdrone.schemas import codec, keys
from llmdrone.schemas import messages as m

WAIT_S = 20.0
REPEAT_S = 0.5


def session(d: deployment.Deployment, host: str, identity: str) -> zenoh.Session:
    """A session as an identity of the site; "none" trusts the site CA but has no certificate."""
    if identity == "none":
        config = {
            "mode": "client",
            "connect": {"endpoints": [d.endpoint(d.router_for(host))]},
            "scouting": {"multicast": {"enabled": False}},
            "transport": {"link": {"tls": {"root_ca_certificate": str(d.cert_dir / "ca.pem")}}},
        }
    else:
        config = deployment.session_config(d, host, identity)
    return zenoh.open(zenoh.Config.from_json5(json.dumps(config)))


def wait(done: Callable[[], object], step_s: float = 0.1, each: Callable[[], None] = lambda: None) -> None:
    """Until done() is true or WAIT_S has passed, call each() and sleep step_s."""
    deadline = time.monotonic() + WAIT_S
    while not done() and time.monotonic() < deadline:
        each()
        time.sleep(step_s)


def answers(s: zenoh.Session, key: str, request: m.Message) -> list[str]:
    out = []
    for reply in s.get(key, payload=codec.encode(request), timeout=5):
        out.append("ok" if reply.ok is not None else "error")
    return out


def main() -> None:
    file, host, identity, action = sys.argv[1:5]
    d = deployment.load(Path(file))
    try:
        s = session(d, host, identity)
    except zenoh.ZError as exc:
        print(json.dumps({"connected": False, "error": str(exc)[:200]}))
        return
    result: dict[str, object] = {"connected": True}
    time.sleep(1.0)
    if action == "build":
        request = m.DesignRequest(build_id="probe", text="row 0", grid=4)
        result["answers"] = answers(s, keys.PLANNER_BUILD.key(d.site), request)
    elif action == "fly":
        target = m.DroneTarget(build_id="probe", action_id=0, drop_m=(0.05, 0.05, 0.0))
        result["answers"] = answers(s, keys.DRONE_PLACE.key(d.site), target)
    elif action == "forge":
        viewer = session(d, host, "viewer")
        got: list[str] = []
        viewer.declare_subscriber(keys.VISION_OBSERVATION.key(d.site), lambda sample: got.append("seen"))
        forged = m.Observation(
            build_id="x", action_id=0, stamp_ns=0, pad_found=True, cell=(1, 1), changed_px=1
        )
        wait(lambda: got, REPEAT_S, lambda: s.put(keys.VISION_OBSERVATION.key(d.site), codec.encode(forged)))
        result["seen"] = len(got)
        viewer.close()
    elif action == "truth":
        truths: list[m.SimTruth] = []
        s.declare_subscriber(keys.SIM_TRUTH.key(d.site), lambda sample: truths.append(
            codec.decode(sample.payload.to_bytes(), m.SimTruth)))  # fmt: skip
        wait(lambda: truths)
        result["blocks"] = [list(c) for c in truths[0].blocks_on_pad] if truths else None
    elif action == "listen":
        got = []
        s.declare_subscriber(keys.everything(d.site), lambda sample: got.append(str(sample.key_expr)))
        wait(lambda: got)
        result["messages"] = len(got)
    s.close()
    print(json.dumps(result))


if __name__ == "__main__":
    main()
