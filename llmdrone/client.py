"""`llmdrone build`: submit a design request to a running system and follow it to the end; and
`llmdrone drone refill`, the operator's word that the supply is full again."""

from __future__ import annotations

import argparse
import queue
import sys
import time
import uuid
from typing import Any, TextIO

from llmdrone.actors.runtime import Actor, QueryError
from llmdrone.base.errors import LlmDroneError
from llmdrone.progress import ProgressLine
from llmdrone.schemas import keys
from llmdrone.schemas.messages import (
    BuildProgress,
    BuildResult,
    DesignRequest,
    Plan,
    StatusRequest,
    SupplyRefill,
    SupplyState,
)

ACCEPT_TIMEOUT_S = 10.0
PLANNER_WAIT_S = 30.0
PLANNER_RESTART_WAIT_S = 90.0
TICK_S = 0.5
"""How often a terminal's progress line redraws its clock between updates."""


class BuildError(LlmDroneError):
    pass


def new_build_id() -> str:
    return time.strftime("%Y%m%d-%H%M%S-") + uuid.uuid4().hex[:6]


def follow_build(
    actor: Actor,
    text: str,
    grid: int,
    planner: str = "offline",
    *,
    replanning: bool = True,
    best_effort: bool = False,
    timeout_s: float = 1800.0,
    planner_wait_s: float = PLANNER_WAIT_S,
    out: TextIO = sys.stdout,
) -> BuildResult:
    """Send a design request to the planner, print its progress, and return its result."""
    build_id = new_build_id()
    events: queue.Queue[BuildProgress | BuildResult | Plan] = queue.Queue()

    def mine(msg: BuildProgress | BuildResult | Plan) -> None:
        if msg.build_id == build_id:
            events.put(msg)

    actor.subscribe((keys.PLANNER_PLAN, keys.PLANNER_PROGRESS, keys.PLANNER_RESULT), mine)
    if actor.wait_for(["planner"], planner_wait_s):
        raise BuildError(
            f"no planner is running on site {actor.site!r} (waited {planner_wait_s:g} s); "
            "start one with `llmdrone up` or `llmdrone actor planner`"
        )
    request = DesignRequest(
        build_id=build_id,
        text=text,
        grid=grid,
        planner=planner,
        replanning=replanning,
        best_effort=best_effort,
    )
    try:
        accepted = actor.query(keys.PLANNER_BUILD, request, timeout_s=ACCEPT_TIMEOUT_S)
    except QueryError as exc:
        raise BuildError(str(exc)) from exc
    if not accepted.ok:
        raise BuildError(f"the planner refused the build: {accepted.error}")
    grid = accepted.grid or grid
    print(
        f"build {build_id}: {_short(text)!r} on a {grid}x{grid} grid, {planner} planner"
        + ("" if replanning else ", replanning off"),
        file=out,
        flush=True,
    )
    progress = ProgressLine(out)
    try:
        return _follow(actor, build_id, events, progress, timeout_s)
    finally:
        progress.close()


def _follow(
    actor: Actor,
    build_id: str,
    events: queue.Queue[BuildProgress | BuildResult | Plan],
    progress: ProgressLine,
    timeout_s: float,
) -> BuildResult:
    deadline = time.monotonic() + timeout_s
    wait_s = TICK_S if progress.live else 5.0
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            raise BuildError(f"the build did not finish within {timeout_s:g} s")
        try:
            msg = events.get(timeout=min(left, wait_s))
        except queue.Empty:
            progress.tick()
            if not actor.alive("planner"):
                finished = _after_planner_restart(actor, build_id, progress)
                if finished is not None:
                    return finished
            continue
        if isinstance(msg, BuildResult):
            return msg
        if isinstance(msg, Plan):
            progress.note(describe_plan(msg))
        else:
            progress.update(msg)


def follow_args(actor: Actor, args: argparse.Namespace, **options: Any) -> BuildResult:
    """follow_build with the options that `build` and `demo` share (cli.py's _build_arguments)."""
    return follow_build(
        actor,
        args.request,
        args.grid,
        args.planner,
        replanning=not args.no_replan,
        timeout_s=args.timeout,
        **options,
    )


def _after_planner_restart(actor: Actor, build_id: str, progress: ProgressLine) -> BuildResult | None:
    """The planner went away mid-build: wait for it to come back, then ask whether it still has
    the build. It resumes builds from its journal; one it has no record of is not waited on."""
    progress.note(f"build {build_id}: the planner is gone; waiting up to {PLANNER_RESTART_WAIT_S:g} s for it")
    start = time.monotonic()
    if actor.wait_for(["planner"], PLANNER_RESTART_WAIT_S):
        raise BuildError(
            f"the planner went away during the build and was not back within {PLANNER_RESTART_WAIT_S:g} s"
        )
    try:
        status = actor.query(
            keys.PLANNER_STATUS, StatusRequest(build_id=build_id), timeout_s=ACCEPT_TIMEOUT_S
        )
    except QueryError as exc:
        raise BuildError(f"the planner came back but cannot say how the build stands: {exc}") from exc
    if status.state == "unknown":
        raise BuildError(f"the planner restarted and has no record of build {build_id}")
    progress.note(
        f"build {build_id}: the planner is back after {time.monotonic() - start:.1f} s; "
        f"the build is {status.state}"
    )
    return status.result if status.state in ("done", "failed") else None


def _short(text: str, most: int = 80) -> str:
    """A request as the user sees it echoed: the start of a long one, and how long it was."""
    return text if len(text) <= most else f"{text[:most]}... ({len(text)} characters)"


def describe_plan(msg: Plan) -> str:
    kind = "plan" if msg.revision == 0 else f"replan {msg.revision}"
    return f"  {kind}: {msg.title}, {len(msg.target)} cells. {msg.reasoning}"


def summarise(result: BuildResult) -> str:
    lines = [
        f"target cells (last plan): {result.final_target}",
        f"final cells:              {result.final_cells}",
        f"placed {result.placed}, misplaced {result.misplaced}, replanned {result.replans} "
        f"time(s), in {result.elapsed_s:.1f} s",
        f"planner: {result.planner_calls} call(s), invalid answers {result.plan_failures or 'none'}, "
        f"repairs {result.plan_repairs or 'none'}",
        f"final IoU: {result.iou_final:.3f}",
        f"IoU against first plan: {result.iou_first:.3f}",
        f"final whole-pad check: {result.final_check or 'not made'}",
    ]
    if not result.replanning:
        lines.append("replanning was off: every cell of the first plan was flown, whatever landed where")
    if result.planner_attempts:
        lines.insert(
            4,
            f"model: {result.planner_attempts} request(s), {result.input_tokens} tokens in, "
            f"{result.output_tokens} out, {result.cache_read_tokens} read from the cache and "
            f"{result.cache_write_tokens} written to it, ${result.cost_usd:.4f}",
        )
    if not result.ok:
        lines.append(f"build FAILED: {result.error}")
    return "\n".join(lines)


def refill_supply(actor: Actor) -> SupplyState:
    """Tell the drone that every supply slot holds a block again. A simulated supply refills
    itself when told; a real one is refilled by hand, before this."""
    request = SupplyRefill()
    supply = actor.query(keys.DRONE_REFILL, request, timeout_s=10)
    if actor.alive("sim"):
        actor.query(keys.SIM_REFILL, request, timeout_s=10)
    return supply
