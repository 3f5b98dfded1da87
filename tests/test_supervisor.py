"""`llmdrone up` supervising real actor processes."""

import signal
import subprocess
from pathlib import Path

import pytest

from tests.conftest import actor, free_endpoint, llmdrone, llmdrone_up, wait_until

pytestmark = pytest.mark.integration


def children(pid: int) -> list[int]:
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            found.append(int(stat.parent.name))
    return found


@pytest.mark.timeout(120)
def test_a_dead_actor_is_restarted_then_given_up_on(tmp_path, site):
    endpoint = free_endpoint()
    with (
        llmdrone_up(endpoint, site, tmp_path, "--actors", "coordsync", "--max-restarts", "1") as up,
        actor("cli", endpoint, site) as cli,
    ):
        assert cli.wait_for(["coordsync"], 60) == []
        first = children(up.pid)
        assert len(first) == 1
        subprocess.run(["kill", "-9", str(first[0])], check=True)
        assert wait_until(lambda: children(up.pid) not in ([], first), timeout_s=30)
        assert wait_until(lambda: cli.alive("coordsync"), timeout_s=60), "not restarted"
        subprocess.run(["kill", "-9", str(children(up.pid)[0])], check=True)
        up.wait(30)
    assert up.returncode == 1, "up must fail once an actor is given up on"
    said = (tmp_path / "up.log").read_text()
    assert "coordsync exited with code -9; restarting (1/1)" in said
    assert "gave up after 1 restarts" in said


@pytest.mark.timeout(120)
def test_ctrl_c_stops_every_actor(tmp_path, site):
    endpoint = free_endpoint()
    with (
        llmdrone_up(endpoint, site, tmp_path, "--actors", "coordsync,drone") as up,
        actor("cli", endpoint, site) as cli,
    ):
        assert cli.wait_for(["coordsync", "drone"], 60) == []
        kids = children(up.pid)
        up.send_signal(signal.SIGINT)
        assert up.wait(30) == 0
        assert wait_until(lambda: not cli.alive("coordsync") and not cli.alive("drone"), 10)
    assert all(not Path(f"/proc/{k}").exists() for k in kids)


def test_a_taken_endpoint_is_a_clear_error(router, tmp_path):
    result = llmdrone("up", "--listen-router", router, "--actors", "drone", timeout=60)
    assert result.returncode != 0
    assert f"cannot listen on {router}" in result.stderr
