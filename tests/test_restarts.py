"""Each actor but the sim SIGKILLed on its own mid-build, on one host under `up`, which restarts
it: the build still ends with every block where the plan wants it, once, and the result agrees
with the sim's ground truth."""

from __future__ import annotations

import io
import os
import signal
import threading

import pytest

from llmdrone.actors.registry import SIM_DEPLOYMENT
from llmdrone.client import follow_build
from llmdrone.schemas import keys
from llmdrone.schemas import messages as m
from tests.conftest import ROUTE_TIMEOUT_S, actor, actor_pid, free_endpoint, llmdrone_up, wait_until

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]


@pytest.mark.parametrize("victim", ["planner", "coordsync", "drone", "vision", "recorder"])
def test_a_build_survives_one_actor_killed(tmp_path, site, victim):
    endpoint = free_endpoint()
    record = tmp_path / "build.mcap"
    args = ("--grid", "6", "--record", str(record))
    truths: list[m.SimTruth] = []
    with llmdrone_up(endpoint, site, tmp_path / "logs", *args) as up, actor("cli", endpoint, site) as cli:
        assert cli.wait_for(SIM_DEPLOYMENT, 90) == []
        cli.subscribe(keys.SIM_TRUTH, truths.append)
        placed = threading.Event()
        cli.subscribe(keys.PLANNER_PROGRESS, lambda p: p.placed >= 1 and placed.set())

        def kill_when_building() -> None:
            assert placed.wait(150), "the build placed no block"
            pid = actor_pid(victim, site)
            assert pid is not None, f"no {victim} process"
            os.kill(pid, signal.SIGKILL)

        killer = threading.Thread(target=kill_when_building)
        killer.start()
        out = io.StringIO()
        result = follow_build(cli, "a 4 by 1 rectangle", 6, out=out, timeout_s=200)
        killer.join()
        wait_until(lambda: truths and sorted(truths[-1].blocks_on_pad) == result.final_cells, ROUTE_TIMEOUT_S)
        assert up.poll() is None
    log = (tmp_path / "logs" / "up.log").read_text()
    assert f"{victim} exited with code -9; restarting" in log, log
    assert result.ok, out.getvalue() + result.error
    assert result.final_cells == result.final_target and len(result.final_cells) == 4
    assert truths and sorted(truths[-1].blocks_on_pad) == result.final_cells, "nothing lost, nothing doubled"
    if victim == "recorder":
        parts = sorted(tmp_path.glob("build*.mcap"))
        assert len(parts) == 2, f"a restarted recorder starts a new part: {parts}"
