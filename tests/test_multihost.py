"""Three hosts in network namespaces of our own, with the shipped three-host deployment file
rewritten for their addresses: a build with vision on another host than the drone, over mutual
TLS with access control on, and what a peer without the right certificate cannot do."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from llmdrone import deployment
from tests.conftest import log_tails
from tests.netns import Hosts, needs_netns

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]
DEPLOY = Path(__file__).parents[1] / "deploy"
HOSTS = ["drone", "gpu", "laptop"]


def deployment_for(
    hosts: Hosts,
    folder: Path,
    grid: int = 4,
    sim: tuple[str, ...] = ("--speed", "2", "--fps", "10"),
    drone: tuple[str, ...] = ("--profile", "fast"),
) -> Path:
    """The shipped three-host file at this test's addresses, with the sim's and the drone's
    options of a test: twice real time, the fast flight profile."""
    text = (DEPLOY / "three-hosts.toml").read_text()
    for name in HOSTS:
        text = re.sub(rf'(\[hosts\.{name}\]\naddress = )"[^"]*"', rf'\1"{hosts.address[name]}"', text)
    text = re.sub(r"^grid = \d+", f"grid = {grid}", text, flags=re.M)
    line = 'actors = ["sim", "coordsync", "drone"]'
    assert line in text, "the drone host of the shipped file runs the sim, coordsync and the drone"
    options = f"options = {{ sim = {json.dumps(list(sim))}, drone = {json.dumps(list(drone))} }}"
    text = text.replace(line, f"{line}\n{options}")
    path = folder / "three-hosts.toml"
    path.write_text(text)
    return path


def up_everywhere(hosts: Hosts, file: Path, tmp_path: Path) -> None:
    for name in HOSTS:
        logs = tmp_path / "logs" / name
        record = ["--record", str(tmp_path / "build.mcap")] if name == "laptop" else []
        hosts.start(
            name,
            f"up-{name}",
            "up",
            "--deployment",
            str(file),
            "--host",
            name,
            "--log-dir",
            str(logs),
            *record,
        )


def probe(hosts: Hosts, file: Path, host: str, identity: str, action: str) -> dict:
    script = str(Path(__file__).parent / "bus_probe.py")
    done = hosts.run(host, "python", script, str(file), host, identity, action, timeout=60)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.fixture
def site(tmp_path):
    needs_netns()
    with Hosts(HOSTS, tmp_path / "logs") as hosts:
        file = deployment_for(hosts, tmp_path)
        certs = hosts.run("laptop", "python", "-m", "llmdrone", "deploy", "certs", "--deployment", str(file))
        assert certs.returncode == 0, certs.stderr
        up_everywhere(hosts, file, tmp_path)
        yield hosts, file


def build(hosts: Hosts, file: Path, request: str = "a 3 by 1 rectangle", timeout: float = 180):
    return hosts.run(
        "laptop", "python", "-m", "llmdrone", "build", request, "--deployment", str(file), "--host", "laptop",
        "--wait", "90", "--timeout", str(timeout), timeout=timeout + 30,
    )  # fmt: skip


def test_a_build_across_three_hosts_over_tls(site, tmp_path):
    hosts, file = site
    result = build(hosts, file)
    assert result.returncode == 0, result.stdout + result.stderr + log_tails(tmp_path / "logs")
    assert "final IoU: 1.000" in result.stdout
    d = deployment.load(file)
    assert d.security == "tls" and d.hosts["gpu"].actors == ["vision"]


def test_what_the_access_control_refuses(site):
    hosts, file = site
    assert probe(hosts, file, "gpu", "none", "connect")["connected"] is False, "no certificate, no session"
    viewer = probe(hosts, file, "gpu", "viewer", "listen")
    assert viewer["connected"] and viewer["messages"] > 0, "a viewer sees everything"
    assert probe(hosts, file, "gpu", "viewer", "build")["answers"] == [], "a viewer cannot start a build"
    assert probe(hosts, file, "gpu", "viewer", "fly")["answers"] == [], "a viewer cannot move the drone"
    assert probe(hosts, file, "laptop", "planner", "fly")["answers"] == [], "only coordsync sends the drone"
    assert probe(hosts, file, "laptop", "coordsync", "forge")["seen"] == 0, "a forged observation is dropped"
    assert probe(hosts, file, "gpu", "vision", "forge")["seen"] > 0, "vision's own observation passes"
