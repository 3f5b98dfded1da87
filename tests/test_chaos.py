"""A 10x10 build of 20 blocks across three hosts while a seeded schedule SIGKILLs a random actor
every few seconds, each at least once (all but the sim, which stands for the physical world), and
cuts the planner's host off the network for 10 s. At the end the sim's ground truth must equal
the final plan, the build's result must agree with it, and the recording's parts must hold every
plan and every command. (An undisturbed build across three hosts is test_multihost's.)"""

from __future__ import annotations

import json
import os
import random
import re
import signal
import time
from pathlib import Path

import pytest

from llmdrone.recorder.mcapfile import RecordingError, read_messages
from llmdrone.recorder.recover import recover
from llmdrone.schemas import messages as m
from tests.conftest import actor_pid, log_tails
from tests.netns import Hosts, needs_netns
from tests.test_multihost import HOSTS, deployment_for, probe

pytestmark = [pytest.mark.integration, pytest.mark.timeout(900)]
REQUEST = "a 5 by 4 rectangle"
BLOCKS = 20
VICTIMS = ["planner", "coordsync", "drone", "vision", "recorder"]
SEED = 7


def chaos_file(hosts: Hosts, folder: Path, site: str) -> Path:
    pad = folder / "pad.toml"
    # The whole build from one full supply, with spares: a drone killed holding a block leaves
    # it in the tray when it comes back, and that block is gone from the supply.
    pad.write_text(f"supply_slots = {BLOCKS + 5}\n")
    # A 20-block build flies longer than the stock battery's 7 minutes: the test's drone has two.
    sim = ("--speed", "3", "--fps", "10", "--pad", str(pad), "--battery-mah", "600")
    path = deployment_for(hosts, folder, grid=10, sim=sim, drone=("--pad", str(pad), "--profile", "fast"))
    text = re.sub(r'^site = "[^"]*"', f'site = "{site}"', path.read_text(), flags=re.M)
    path = folder / f"{site}.toml"
    path.write_text(text)
    return path


def run_storm(hosts: Hosts, tmp_path: Path, site: str) -> dict:
    folder = tmp_path / site
    folder.mkdir()
    file = chaos_file(hosts, folder, site)
    certs = hosts.run("laptop", "python", "-m", "llmdrone", "deploy", "certs", "--deployment", str(file))
    assert certs.returncode == 0, certs.stderr
    ups = []
    for name in HOSTS:
        record = ["--record", str(folder / "build.mcap")] if name == "laptop" else []
        logs = str(folder / "logs" / name)
        args = ["--deployment", str(file), "--host", name, "--log-dir", logs, "--max-restarts", "5", *record]
        ups.append(hosts.start(name, f"{site}-up-{name}", "up", *args))
    args = ["--deployment", str(file), "--host", "laptop", "--wait", "90", "--timeout", "600"]
    build = hosts.start("laptop", f"{site}-build", "build", REQUEST, *args)
    start = time.monotonic()
    kills: list[str] = []
    rng = random.Random(SEED)
    order = rng.sample(VICTIMS, len(VICTIMS))
    time.sleep(8)
    for i, victim in enumerate(order):
        if build.poll() is not None:
            break
        pid = actor_pid(victim, site)
        if pid is not None:
            os.kill(pid, signal.SIGKILL)
            kills.append(victim)
        if i == 2:
            hosts.cut("laptop")
            time.sleep(10)
            hosts.mend("laptop")
        time.sleep(rng.uniform(4, 7))
    build.wait(700)
    elapsed = time.monotonic() - start
    output = (hosts.log_dir / f"{site}-build.log").read_text()
    truth = probe(hosts, file, "drone", "viewer", "truth")["blocks"]
    for up in ups:
        hosts.stop(up)
    planner_log = "".join(p.read_text() for p in (folder / "logs" / "laptop").glob("planner.log*"))
    return {
        "file": file,
        "folder": folder,
        "code": build.returncode,
        "output": output,
        "truth": truth,
        "elapsed_s": elapsed,
        "kills": kills,
        "retries": planner_log.count("sending it again"),
    }


def recorded(folder: Path) -> dict[str, list]:
    found: dict[str, list] = {"plans": [], "observations": [], "places": [], "results": []}
    for part in sorted(folder.glob("build*.mcap")):
        try:
            messages = list(read_messages(part))
        except RecordingError:  # the part of a recorder killed mid-write: recover it, as a user would
            rescued = part.with_suffix(".recovered")
            recover(part, rescued)
            messages = list(read_messages(rescued))
        for _, msg, _ in messages:
            if isinstance(msg, m.Plan):
                found["plans"].append(msg)
            elif isinstance(msg, m.Observation):
                found["observations"].append(msg)
            elif isinstance(msg, m.QueryRecord) and msg.key.endswith("/coordsync/place") and msg.reply:
                found["places"].append(msg)
            elif isinstance(msg, m.BuildResult):
                found["results"].append(msg)
    return found


def final_cells(output: str) -> list[list[int]]:
    line = next(x for x in output.splitlines() if x.startswith("final cells:"))
    return [list(map(int, c)) for c in re.findall(r"\((\d+), (\d+)\)", line)]


def test_a_build_survives_kills_and_a_cut_link(tmp_path):
    needs_netns()
    with Hosts(HOSTS, tmp_path / "logs") as hosts:
        storm = run_storm(hosts, tmp_path, "storm" + hosts.tag)
    report = {
        "kills": storm["kills"],
        "took_s": round(storm["elapsed_s"], 1),
        "actions_sent_again": storm["retries"],
    }
    (tmp_path / "chaos.json").write_text(json.dumps(report))
    print("chaos:", json.dumps(report))
    assert storm["code"] == 0, storm["output"] + log_tails(storm["folder"] / "logs")
    assert sorted(storm["kills"]) == sorted(VICTIMS), "every actor but the sim was killed once"
    cells = final_cells(storm["output"])
    assert len(cells) == BLOCKS and sorted(storm["truth"]) == sorted(cells), "nothing lost, nothing doubled"
    assert "final IoU: 1.000" in storm["output"]
    found = recorded(storm["folder"])
    revisions = sorted({p.revision for p in found["plans"]})
    assert revisions == list(range(len(revisions))) and revisions, "every plan is in the recording"
    placed = {json.loads(r.request)["action_id"] for r in found["places"]}
    assert len(placed) >= BLOCKS, f"every placement command and its reply is recorded ({len(placed)})"
    assert found["results"] and found["results"][-1].ok
