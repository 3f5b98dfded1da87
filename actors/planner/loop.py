"""The build loop the planner owns: plan, place the next block, wait for vision to say where it
landed, and replan when it landed in the wrong cell."""

from __future__ import annotations

import threading
import time
from collections import Counter
from typing import NamedTuple

import msgspec

from llmdrone.actors.planner.backends import PlannerBackend, PlanningError
from llmdrone.actors.planner.config import PlannerConfig
from llmdrone.actors.planner.journal import Action, Journal, Unfinished
from llmdrone.actors.planner.layout import placing_order
from llmdrone.actors.planner.planning import Exchange, Planner
from llmdrone.actors.planner.prompt import Misplacement, PlanDraft, PlanningContext
from llmdrone.actors.planner.scene import iou
from llmdrone.actors.runtime import Bus, QueryError
from llmdrone.base.errors import LlmDroneError
from llmdrone.schemas import keys
from llmdrone.schemas.messages import (
    BuildProgress,
    BuildResult,
    Cell,
    CellDoubt,
    CellState,
    DesignRequest,
    Failure,
    LlmExchange,
    Observation,
    PickupObservation,
    PlaceRequest,
    Plan,
    SceneRequest,
    SceneState,
)

PLACE_TIMEOUT_S = 180.0
OBSERVATION_TIMEOUT_S = 20.0
SCENE_TIMEOUT_S = 15.0
SCENE_ATTEMPTS = 3
FINAL_LOOKS = 3
"""Fresh frames the final whole-pad check asks vision to judge the build's pad on, before a
disagreement stops the build."""
NOT_REACHED = "not made: the build did not reach its end"
RECORDED_OBSERVATION_WAIT_S = 3.0
"""For an action the drone had flown before: its observation can only come from history."""
MAX_REPLANS = 10
MAX_BLOCKED = 3
"""Cells found blocked in one build before it stops: more means something is wrong with the
pad, not with a cell."""
PLACE_ATTEMPTS = 5
PICKUP_TRIES = 3
"""Actions flown for one cell in a row whose block vision saw stay in the supply."""
PICKUP_WAIT_S = 2.0
"""Vision judges a pickup when the drone flies on from the supply, long before the drop-off
ends: its verdict is there when the placement returns, or soon after."""
PAUSE_LIMIT_S = 600.0
OPERATOR_POLL_S = 2.0


SENT_AGAIN = frozenset({Failure.UNREACHABLE, Failure.LINK_LOST, Failure.NOT_SETTLED})
"""Failures that a repeat of the same action may get past, once the actors on the way are back
(or the gust that kept the drone from settling has passed)."""


class Landing(NamedTuple):
    """Where an action's block came to rest, as vision saw it."""

    cell: Cell | None
    level: int = 0
    unseen: str = ""
    """With no cell: why vision found it nowhere."""
    disturbed: str = ""
    """What vision saw move besides the block, when it did."""


class BuildFailed(LlmDroneError):
    pass


class CellBlocked(LlmDroneError):
    """The drone could not lower a block onto the cell: something is in the way."""


class Observations:
    """Vision's observations of drop-offs and pickups, kept until the build loop asks for the
    one it waits on."""

    def __init__(self) -> None:
        self._seen: dict[tuple[type, str, int], Observation | PickupObservation] = {}
        self._arrived = threading.Condition()

    def add(self, observation: Observation | PickupObservation) -> None:
        with self._arrived:
            self._seen[(type(observation), observation.build_id, observation.action_id)] = observation
            self._arrived.notify_all()

    def wait(self, build_id: str, action_id: int, timeout_s: float) -> Observation | None:
        seen = self._wait((Observation, build_id, action_id), timeout_s)
        return seen if isinstance(seen, Observation) else None

    def pickup(self, build_id: str, action_id: int, timeout_s: float) -> PickupObservation | None:
        seen = self._wait((PickupObservation, build_id, action_id), timeout_s)
        return seen if isinstance(seen, PickupObservation) else None

    def _wait(self, key: tuple[type, str, int], timeout_s: float) -> Observation | PickupObservation | None:
        deadline = time.monotonic() + timeout_s
        with self._arrived:
            while key not in self._seen:
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._arrived.wait(left)
            return self._seen.pop(key)


class Build:
    """One design request carried through to a BuildResult."""

    def __init__(
        self,
        actor: Bus,
        request: DesignRequest,
        backend: PlannerBackend,
        config: PlannerConfig,
        observations: Observations,
        existing: tuple[Cell, ...] = (),
        journal: Journal | None = None,
        resume: Unfinished | None = None,
    ) -> None:
        self.actor = actor
        self.request = request
        self.existing = existing
        """Blocks already on the pad when the build starts, from earlier builds."""
        self.planner = Planner(backend, config, on_exchange=self.record_exchange)
        self.keep_model_order = config.prompt == "paper"
        """The paper's prompt has the model choose the build order; any other is reordered so
        that no block is lowered between two placed neighbours where another order exists."""
        self.observations = observations
        self.journal = journal
        self.started = time.monotonic()
        self.plans: list[Plan] = []
        self.placed: list[Cell] = []
        self.misplaced = 0
        self.blocked: set[Cell] = set()
        """Cells where the drone could not lower a block: the plan goes around them."""
        self.next_action = 0
        self.final_check = NOT_REACHED
        self._in_flight: Action | None = None
        """An action that was sent but not seen to land when the planner stopped."""
        if resume is not None:
            self._restore(resume)
        elif journal is not None:
            journal.begin(request, existing)

    def _restore(self, resume: Unfinished) -> None:
        self.plans = list(resume.plans)
        for action in resume.actions:
            if action.state == "landed" and action.landed is not None:
                self.placed.append(action.landed)
                self.misplaced += action.landed != action.cell
            elif action.state == "sent":
                self._in_flight = action
            elif action.state == "blocked":
                self.blocked.add(action.cell)
        self.next_action = max((a.action_id for a in resume.actions), default=-1) + 1
        # A cell is done once a block is on it; with replanning off, once its action landed anywhere.
        landed = {a.cell for a in resume.actions if a.state == "landed"}
        done = set(self.placed) if self.request.replanning else landed
        if self.plans:
            for cell in [c for c in self.plans[-1].new if c in done]:
                self._continue_plan(cell)

    def run(self) -> BuildResult:
        error = ""
        try:
            if self._in_flight is not None:
                self._progress(
                    "resuming", f"resuming after a restart: action {self._in_flight.action_id} was in flight"
                )
                self._finish_action(self._in_flight.action_id, self._in_flight.cell)
            if not self.plans:
                self._plan(
                    PlanningContext(self.request.text, self.request.grid, occupied=self.existing), cause=""
                )
            self._place_all()
            self._check_final_pad()
        except (BuildFailed, PlanningError) as exc:
            error = str(exc)
            if self.placed and self.final_check == NOT_REACHED:
                self._look_after_stop()
            self._progress("failed", error)
        except Exception as exc:  # a bug or an SDK surprise still ends the build with a result
            error = f"the planner failed unexpectedly: {exc!r}"
            self.actor.log("error", error)
            self._progress("failed", error)
        result = self._result(error)
        if self.journal is not None:
            self.journal.finish(result)
        self.actor.publish(keys.PLANNER_RESULT, result)
        if result.ok:
            self._progress("done", f"final IoU {result.iou_final:.3f}")
        return result

    def _place_all(self) -> None:
        while queue := list(self.plans[-1].new):
            cell = queue[0]
            action = self.next_action
            self.next_action += 1
            self._finish_action(action, cell)

    def _finish_action(self, action: int, cell: Cell, pickup_try: int = 1) -> None:
        """Place one block (again, for an action resumed after a restart: the drone flies each
        action once), see where it landed, and replan if it is not where it was meant to go."""
        self._wait_reachable()
        if self.journal is not None:
            self.journal.sent(self.request.build_id, action, cell)
        self._progress("placing", f"placing block {len(self.placed) + 1} at {cell}")
        try:
            flown_before = self._place(action, cell)
        except CellBlocked as exc:
            self._go_around(action, cell, str(exc))
            return
        self._progress("verifying", f"checking where block {len(self.placed) + 1} landed")
        pickup = (
            None if flown_before else self.observations.pickup(self.request.build_id, action, PICKUP_WAIT_S)
        )
        landed, level, unseen, disturbed = self._landed(action, flown_before)
        if landed is None and pickup is not None and pickup.picked is False:
            self._pickup_failed(action, cell, pickup, pickup_try)
            return
        if landed is None:
            raise BuildFailed(f"vision did not see block {len(self.placed) + 1} land: {unseen}")
        self.placed.append(landed)
        if self.journal is not None:
            self.journal.landed(self.request.build_id, action, landed)
        if disturbed:
            raise BuildFailed(
                f"block {len(self.placed)}, meant for {cell}, {disturbed}: it knocked a block already there "
                f"or left blocks leaning on each other, which the camera cannot tell from seated ones. "
                f"Look at {landed} and the cells beside it, fix them, and send the build again"
            )
        if landed == cell and level == 0:
            self._continue_plan(cell)
            return
        self.misplaced += 1
        if level:
            cause = f"block meant for {cell} came to rest on top of the block in {landed}"
        else:
            cause = f"block meant for {cell} landed in {landed}"
        if not self.request.replanning:
            self._progress("placing", f"{cause}; replanning is off, so the build keeps to its first plan")
            self._continue_plan(cell)
            return
        if len(self.plans) > MAX_REPLANS:
            raise BuildFailed(f"gave up after {MAX_REPLANS} replans")
        self._reconcile()
        self._plan(
            PlanningContext(
                self.request.text,
                self.request.grid,
                occupied=tuple(sorted({*self.existing, *self.placed})),
                misplaced=Misplacement(desired=cell, actual=landed),
                previous_target=tuple(self.plans[-1].target),
                blocked=tuple(sorted(self.blocked)),
            ),
            cause=cause,
        )

    def believed_pad(self) -> dict[Cell, int]:
        """What the build believes is on the pad: blocks per cell, from earlier builds and this one."""
        return dict(Counter([*self.existing, *self.placed]))

    def _check_final_pad(self) -> None:
        """A build ends ok only when vision, judging fresh frames, agrees with what it believes is
        on the pad, cell by cell and level by level. Each look is a new frame; a disagreement that
        stays for FINAL_LOOKS stops the build, naming the cells in doubt."""
        pad = self.believed_pad()
        blocks = sum(pad.values())
        self._progress("verifying", f"checking the whole pad: {blocks} block(s) in {len(pad)} cell(s)")
        trouble, doubt = "", ""
        for look in range(1, FINAL_LOOKS + 1):
            self._wait_reachable()
            scene, trouble = self._judge_pad()
            if scene is None or scene.doubts is None:
                continue
            doubts = scene.doubts
            if not doubts:
                self.final_check = (
                    f"vision's view of the whole pad agreed with the build's {blocks} block(s) in "
                    f"{len(pad)} cell(s), by cell and level (look {look} of {FINAL_LOOKS})"
                ) + _views_said(scene)
                return
            doubt = _doubt_text(scene)
            self.actor.log("warning", f"final check, look {look} of {FINAL_LOOKS}: {doubt}")
        if not doubt:
            self.final_check = f"could not be made in {FINAL_LOOKS} looks: {trouble}"
            raise BuildFailed(
                f"the final whole-pad check could not be made, so the build is not reported done: {trouble}"
            )
        self.final_check = f"disagreed after {FINAL_LOOKS} looks: {doubt}"
        raise BuildFailed(
            f"the pad is not what the build placed, so it is not reported done: {doubt}. "
            "Look at the pad, clear or fix those cells, and send the build again"
        )

    def _look_after_stop(self) -> None:
        """A build that stopped before its end still says what vision sees of its pad, in one
        look, so that the result names the cells that differ from its record (a block knocked
        off, one that landed where no drop-off frame saw it)."""
        pad = self.believed_pad()
        if self.actor.wait_for(["vision"], 0.0):
            self.final_check = "not made after the build stopped: vision is unreachable"
            return
        scene, trouble = self._judge_pad()
        if scene is None or scene.doubts is None:
            self.final_check = f"could not be made after the build stopped: {trouble}"
        elif not scene.doubts:
            self.final_check = (
                f"after the build stopped, vision's view of the whole pad agreed with its "
                f"{sum(pad.values())} block(s) in {len(pad)} cell(s), by cell and level, in one look"
            ) + _views_said(scene)
        else:
            self.final_check = (
                f"after the build stopped, vision's view disagreed in one look: {_doubt_text(scene)}"
            )

    def _go_around(self, action: int, cell: Cell, error: str) -> None:
        """Something is in the way over a cell: its block is in the drone's tray, and the plan goes
        around the cell, with replanning on; with it off, the first plan goes on without it."""
        if self.journal is not None:
            self.journal.failed(self.request.build_id, action, blocked=True)
        self.blocked.add(cell)
        if len(self.blocked) > MAX_BLOCKED:
            raise BuildFailed(
                f"more than {MAX_BLOCKED} cells were blocked ({sorted(self.blocked)}); last: {error}"
            )
        cause = f"{cell} is blocked: {error}"
        self.actor.log("warning", f"action {action}: {cause}; planning around it")
        if not self.request.replanning:
            self._progress("placing", f"{cause}; replanning is off, so the build goes on without it")
            plan = self.plans[-1]
            self.plans[-1] = msgspec.structs.replace(plan, new=[c for c in plan.new if c != cell])
            return
        if len(self.plans) > MAX_REPLANS:
            raise BuildFailed(f"gave up after {MAX_REPLANS} replans")
        self._plan(
            PlanningContext(
                self.request.text,
                self.request.grid,
                occupied=tuple(sorted({*self.existing, *self.placed})),
                previous_target=tuple(self.plans[-1].target),
                blocked=tuple(sorted(self.blocked)),
            ),
            cause=cause,
        )

    def _pickup_failed(self, action: int, cell: Cell, pickup: PickupObservation, pickup_try: int) -> None:
        """Vision saw the block stay in the supply, and none landed: fly the cell again, a
        bounded number of times."""
        if self.journal is not None:
            self.journal.failed(self.request.build_id, action)
        if pickup_try >= PICKUP_TRIES:
            raise BuildFailed(
                f"vision saw no block leave the supply in {PICKUP_TRIES} tries for {cell} ({pickup.reason}): "
                "check that the supply's slots hold blocks and the drone's magnet, then "
                "`llmdrone drone refill` and send the build again"
            )
        self.actor.log(
            "warning",
            f"action {action}: vision saw no block leave the supply ({pickup.reason}); "
            f"trying again ({pickup_try + 1} of {PICKUP_TRIES})",
        )
        retry = self.next_action
        self.next_action += 1
        self._finish_action(retry, cell, pickup_try + 1)

    def _landed(self, action: int, flown_before: bool) -> Landing:
        """Where an action's block landed, and its level (0 on the pad, 1 on another block):
        vision's observation of it, or, when there is none or it found nothing (vision or the
        planner restarted, the drone answered from its record, the drop-off frames were no use),
        the one new block in vision's view of the pad."""
        wait = RECORDED_OBSERVATION_WAIT_S if flown_before else OBSERVATION_TIMEOUT_S
        observation = self.observations.wait(self.request.build_id, action, wait)
        if observation is not None and observation.cell is not None:
            disturbed = ""
            if observation.disturbed:
                times = observation.changed_px / max(observation.block_px, 1)
                disturbed = f"changed {times:.1f} times a block's image as it landed in {observation.cell}"
            return Landing(observation.cell, observation.level, disturbed=disturbed)
        said = (
            f"vision found it nowhere ({observation.reason})" if observation else "vision sent no observation"
        )
        for _ in range(SCENE_ATTEMPTS):
            self._wait_reachable()
            new = self._unknown_blocks()
            if not new:
                continue
            if len(new) > 1:
                return Landing(
                    None, unseen=f"{said}, and its view of the pad shows {len(new)} unknown blocks: {new}"
                )
            self.actor.log(
                "warning", f"action {action}: {said}; its view of the pad shows the block at {new[0]}"
            )
            return Landing(new[0])
        return Landing(
            None, unseen=f"{said}, and its view of the pad shows no new block in {SCENE_ATTEMPTS} looks"
        )

    def _unknown_blocks(self) -> list[Cell] | None:
        """Blocks vision sees on the build area that the build does not know of; None when vision
        cannot be asked or cannot see the pad."""
        try:
            scene = self.actor.query(
                keys.VISION_SCENE, SceneRequest(stamp_ns=time.time_ns()), timeout_s=SCENE_TIMEOUT_S
            )
        except QueryError as exc:
            self.actor.log("warning", f"cannot ask vision for the whole pad: {exc}")
            return None
        if not scene.pad_found:
            return None
        known = {*self.existing, *self.placed}
        return sorted(c for c in scene.cells if c not in known and max(c) < self.request.grid)

    def _reconcile(self) -> None:
        """Before a replan: count blocks that landed while an actor was down, so that they are
        planned around and not placed again. Neither account wins by default: vision judges the
        build's belief in two fresh frames, and only blocks that both find and the build lacks
        are counted. Fewer blocks than believed are left to the final check, and while any cell
        shows fewer, nothing is counted: a block seen beyond the belief may be one the build
        recorded in another cell, and counting it would count one block twice."""
        first = self._doubts()
        second = self._doubts() if first else None
        if not first or second is None:
            return
        both = {(d.cell, d.seen) for d in first}
        fewer = any(d.seen < d.believed and d.kind != "cannot_tell" for d in [*first, *second])
        for d in second:
            if (d.cell, d.seen) not in both or max(d.cell) >= self.request.grid:
                continue
            if d.seen > d.believed and not fewer:
                self.actor.log(
                    "warning",
                    f"vision sees {d.seen} block(s) in {d.cell} where the build has {d.believed} "
                    f"({d.why}); counting them",
                )
                self.placed += [d.cell] * (d.seen - d.believed)
            else:
                self.actor.log(
                    "warning",
                    f"vision sees {d.seen} block(s) in {d.cell} where the build has {d.believed} "
                    f"({d.why}); the final check looks again",
                )

    def _doubts(self) -> list[CellDoubt] | None:
        """Where vision, judging a fresh frame, disagrees with the build's belief; None when it
        cannot be asked or cannot judge."""
        scene, trouble = self._judge_pad()
        if scene is None:
            self.actor.log("warning", trouble)
        return scene.doubts if scene is not None else None

    def _judge_pad(self) -> tuple[SceneState | None, str]:
        """Vision's judgement of the build's belief in fresh frames, its doubts set (empty when
        it agrees), or None and why it could not judge."""
        expect = [CellState(cell=c, height=h) for c, h in sorted(self.believed_pad().items())]
        try:
            scene = self.actor.query(
                keys.VISION_SCENE,
                SceneRequest(stamp_ns=time.time_ns(), expect=expect),
                timeout_s=SCENE_TIMEOUT_S,
            )
        except QueryError as exc:
            return None, f"vision could not be asked for the whole pad: {exc}"
        if not scene.pad_found or scene.doubts is None:
            return None, f"vision could not judge the pad: {scene.reason or 'no answer to the check'}"
        return scene, ""

    def _wait_reachable(self) -> None:
        """No action starts while an actor it needs is unreachable: the build pauses, and goes on
        when they are back, up to PAUSE_LIMIT_S."""
        needed = ["coordsync", "drone", "vision"]
        missing = self.actor.wait_for(needed, 0.0)
        if not missing:
            return
        self._progress("paused", f"paused: waiting for {', '.join(missing)} to be reachable")
        start = time.monotonic()
        missing = self.actor.wait_for(needed, PAUSE_LIMIT_S)
        if missing:
            raise BuildFailed(f"{', '.join(missing)} stayed unreachable for {time.monotonic() - start:.0f} s")
        self._progress("placing", f"going on after a pause of {time.monotonic() - start:.1f} s")

    def _place(self, action: int, cell: Cell) -> bool:
        """Ask coordsync to place a block. A query cut short because coordsync or the drone went
        away is sent again with the same key once they are back: the drone flies it once. True
        when the drone answered from its record (it had flown the action before)."""
        request = PlaceRequest(build_id=self.request.build_id, action_id=action, cell=cell)
        attempt = 0
        waiting_since: float | None = None
        while attempt < PLACE_ATTEMPTS:
            attempt += 1
            try:
                result = self.actor.query(keys.COORDSYNC_PLACE, request, timeout_s=PLACE_TIMEOUT_S)
            except QueryError as exc:
                if attempt == PLACE_ATTEMPTS or exc.failure not in SENT_AGAIN:
                    raise BuildFailed(str(exc)) from exc
                self.actor.log(
                    "warning",
                    f"action {action}: {exc}; sending it again when coordsync and the drone are back",
                )
                self._wait_reachable()
                continue
            if result.ok:
                if waiting_since is not None:
                    waited = time.monotonic() - waiting_since
                    self._progress("placing", f"placed after {waited:.0f} s waiting for the operator")
                return bool(result.from_record)
            if result.failure == Failure.IN_THE_WAY:
                raise CellBlocked(result.error)
            if result.failure in (Failure.BATTERY, Failure.SUPPLY):
                waiting_since = self._wait_for_operator(result.error, waiting_since)
                attempt -= 1  # the drone flew nothing: waiting is not a failed try
                continue
            if attempt < PLACE_ATTEMPTS and result.failure in SENT_AGAIN:
                self.actor.log("warning", f"action {action}: {result.error}; sending it again")
                self._wait_reachable()
                continue
            raise BuildFailed(f"placing a block at {cell} failed: {result.error}")
        raise AssertionError("unreachable: the last attempt returns or raises")

    def _wait_for_operator(self, why: str, since: float | None) -> float:
        """The drone waits for a fresh battery or a refilled supply: so does the build, up to
        PAUSE_LIMIT_S, asking again every OPERATOR_POLL_S. Returns when the wait began."""
        now = time.monotonic()
        if since is None:
            self._progress("paused", f"paused: {why}")
        elif now - since > PAUSE_LIMIT_S:
            raise BuildFailed(f"the drone waited {PAUSE_LIMIT_S:.0f} s, and is still waiting: {why}")
        time.sleep(OPERATOR_POLL_S)
        return now if since is None else since

    def _plan(self, ctx: PlanningContext, cause: str) -> None:
        self._progress("planning" if not cause else "replanning", cause or "asking the planner")
        self._publish_plan(self.planner.plan(ctx), cause, ctx.occupied)

    def _publish_plan(self, draft: PlanDraft, cause: str, occupied: tuple[Cell, ...]) -> None:
        new = list(draft.new_cells) if self.keep_model_order else placing_order(draft.new_cells, occupied)
        plan = Plan(
            build_id=self.request.build_id,
            revision=len(self.plans),
            title=draft.title,
            grid=self.request.grid,
            new=new,
            existing_used=list(draft.existing_cells_used),
            occupied=sorted(set(occupied)),
            reasoning=draft.reasoning,
            cause=cause,
            planner=self.planner.backend.name,
        )
        self.plans.append(plan)
        if self.journal is not None:
            self.journal.plan(plan)
        self.actor.publish(keys.PLANNER_PLAN, plan)
        self.actor.log("info", f"plan {plan.revision}: {plan.reasoning}", cells=len(plan.target))

    def record_exchange(self, exchange: Exchange) -> None:
        """Put a prompt and its answer on the bus, so that a recording can replay the build."""
        answer = exchange.answer
        self.actor.publish(
            keys.PLANNER_LLM,
            LlmExchange(
                build_id=self.request.build_id,
                stamp_ns=time.time_ns(),
                backend=exchange.backend,
                model=answer.model,
                system_sha256=exchange.system_sha256,
                prompt=exchange.prompt,
                answer=answer.text(),
                input_tokens=answer.usage.input_tokens,
                output_tokens=answer.usage.output_tokens,
                latency_s=exchange.latency_s,
                cache_read_tokens=answer.usage.cache_read_tokens,
                cache_write_tokens=answer.usage.cache_write_tokens,
                attempts=exchange.attempts,
                stop=answer.stop,
                max_tokens=exchange.max_tokens,
            ),
        )

    def _continue_plan(self, done: Cell) -> None:
        """The block landed where planned, or with replanning off anywhere: the same plan goes on
        without that cell."""
        plan = self.plans[-1]
        self.plans[-1] = msgspec.structs.replace(
            plan,
            new=[c for c in plan.new if c != done],
            existing_used=[*plan.existing_used, done],
            occupied=sorted({*plan.occupied, done}),
        )

    def _progress(self, phase: str, text: str) -> None:
        self.actor.publish(
            keys.PLANNER_PROGRESS,
            BuildProgress(
                build_id=self.request.build_id,
                stamp_ns=time.time_ns(),
                phase=phase,  # type: ignore[arg-type]
                placed=len(self.placed),
                planned=len(self.placed) + (len(self.plans[-1].new) if self.plans else 0),
                misplaced=self.misplaced,
                replans=max(len(self.plans) - 1, 0),
                elapsed_s=time.monotonic() - self.started,
                text=text,
            ),
        )

    def _result(self, error: str) -> BuildResult:
        first = self.plans[0].target if self.plans else []
        last = self.plans[-1].target if self.plans else []
        kept = set(self.existing) & set(last)  # earlier blocks the design uses belong to it
        final_cells = sorted(set(self.placed) | kept)
        stats = self.planner.stats
        return BuildResult(
            build_id=self.request.build_id,
            ok=not error,
            request=self.request.text,
            grid=self.request.grid,
            first_target=first,
            final_target=last,
            final_cells=final_cells,
            placed=len(self.placed),
            misplaced=self.misplaced,
            replans=max(len(self.plans) - 1, 0),
            iou_first=iou(final_cells, first) if self.plans else 0.0,
            iou_final=iou(final_cells, last) if self.plans else 0.0,
            elapsed_s=time.monotonic() - self.started,
            error=error,
            planner_calls=self.planner.stats.calls,
            plan_failures=dict(self.planner.stats.failures),
            plan_repairs=dict(self.planner.stats.repairs),
            planner_attempts=len(stats.attempts),
            **stats.totals(),  # type: ignore[arg-type]
            replanning=self.request.replanning,
            final_pad=[CellState(cell=c, height=h) for c, h in sorted(self.believed_pad().items())],
            final_check=self.final_check,
        )


def _doubt_text(scene: SceneState) -> str:
    """Each cell vision doubts, with both accounts, in words."""
    return "; ".join(
        f"{d.cell}: the build has {d.believed} block(s), vision sees {d.seen} ({d.why})"
        for d in scene.doubts or []
    ) + _views_said(scene)


def _views_said(scene: SceneState) -> str:
    """Which cameras judged a whole-pad check, and what a second one settled, in words."""
    if len(scene.views) < 2:
        return ""
    settled = "; ".join(f"{d.cell}, {d.believed} high ({d.why})" for d in scene.settled)
    return f"; judged from cameras {', '.join(scene.views)}" + (
        f", which settled {settled}" if settled else ""
    )
