"""The planner actor: accepts design requests and runs one build at a time."""

from __future__ import annotations

import argparse
import threading
import time
from pathlib import Path

import msgspec

from llmdrone.actors.planner.backends import BACKENDS, PlanningError, make_backend
from llmdrone.actors.planner.config import (
    ConfigError,
    PlannerConfig,
    ReplaySettings,
    add_config_argument,
    load_config,
)
from llmdrone.actors.planner.journal import Journal, Unfinished
from llmdrone.actors.planner.loop import Build, Observations
from llmdrone.actors.registry import DEFAULT_GRID, add_grid_argument
from llmdrone.actors.runtime import Actor, Bus, QueryError, state_dir
from llmdrone.schemas import keys
from llmdrone.schemas.messages import (
    BuildAccepted,
    BuildStatus,
    Cell,
    DesignRequest,
    SceneRequest,
    StatusRequest,
)

MAX_GRID = 50
MAX_REQUEST_CHARS = 2000


class PlannerActor:
    def __init__(
        self, actor: Bus, config: PlannerConfig, pad: int = DEFAULT_GRID, journal: Journal | None = None
    ) -> None:
        self.actor = actor
        self.config = config
        self.pad = pad
        """Cells per side of the pad of this system; a build may use part of it, never more."""
        self.journal = journal
        self.observations = Observations()
        self._busy = threading.Lock()
        self._on_pad: set[Cell] = journal.pad() if journal else set()
        """Blocks placed by earlier builds: the pad is not cleared between builds."""

    def start(self) -> None:
        self.actor.subscribe(
            [keys.VISION_OBSERVATION, keys.VISION_PICKUP], self.observations.add, history=True
        )
        self.actor.serve(keys.PLANNER_BUILD, self.accept)
        self.actor.serve(keys.PLANNER_STATUS, self.status)
        for unfinished in self.journal.unfinished() if self.journal else []:
            self._resume(unfinished)

    def status(self, request: StatusRequest) -> BuildStatus:
        state, result = self.journal.status(request.build_id) if self.journal else ("unknown", None)
        return BuildStatus(build_id=request.build_id, state=state, grid=self.pad, result=result)  # type: ignore[arg-type]

    def _resume(self, unfinished: Unfinished) -> None:
        request = unfinished.request
        config = self._config_for(request)
        try:
            backend = make_backend(request.planner, config)
        except PlanningError as exc:
            backend = make_backend("offline", config)
            self.actor.log("warning", f"build {request.build_id} resumes with the offline planner: {exc}")
        self._busy.acquire()
        self.actor.log("warning", f"resuming build {request.build_id} from the journal")
        build = Build(
            self.actor,
            request,
            backend,
            config,
            self.observations,
            unfinished.existing,
            self.journal,
            unfinished,
        )
        threading.Thread(target=self._run, args=(build,), name="build", daemon=True).start()

    def accept(self, request: DesignRequest) -> BuildAccepted:
        """Check a request, start its build on a thread of its own, and answer at once."""
        if not request.text.strip():
            return self._refuse(request, "the design request is empty")
        if len(request.text) > MAX_REQUEST_CHARS:
            return self._refuse(
                request, f"the design request is {len(request.text)} characters; at most {MAX_REQUEST_CHARS}"
            )
        request = msgspec.structs.replace(request, grid=request.grid or self.pad)
        if not 1 <= request.grid <= min(MAX_GRID, self.pad):
            return self._refuse(
                request,
                f"this system's pad is {self.pad}x{self.pad}: ask for --grid 1 to {self.pad}, or leave "
                "it out",
            )
        config = self._config_for(request)
        try:
            backend = make_backend(request.planner, config)
        except PlanningError as exc:
            return self._refuse(request, str(exc))
        if not self._busy.acquire(blocking=False):
            return self._refuse(request, "another build is running")
        self.actor.log(
            "info", f"build {request.build_id}: {request.text[:200]!r} on {request.grid}x{request.grid}"
        )
        existing = self._pad_now(request.grid)
        build = Build(self.actor, request, backend, config, self.observations, existing, self.journal)
        threading.Thread(target=self._run, args=(build,), name="build", daemon=True).start()
        return BuildAccepted(build_id=request.build_id, ok=True, grid=request.grid)

    def _config_for(self, request: DesignRequest) -> PlannerConfig:
        """The settings for one build: its request may ask for best effort."""
        if request.best_effort:
            return msgspec.structs.replace(self.config, best_effort=True)
        return self.config

    def _pad_now(self, grid: int) -> tuple[Cell, ...]:
        """The blocks on the pad as a build starts: what vision sees, when it can be asked, for
        the pad may have changed (a fresh sim, a person's hand) since the planner's last build;
        else what the planner remembers."""
        remembered = {c for c in self._on_pad if max(c) < grid}
        scene = None
        if self.actor.alive("vision"):
            try:
                scene = self.actor.query(
                    keys.VISION_SCENE, SceneRequest(stamp_ns=time.time_ns()), timeout_s=3.0
                )
            except QueryError as exc:
                self.actor.log("warning", f"cannot ask vision for the pad, going by memory: {exc}")
        if scene is None or not scene.pad_found:
            return tuple(sorted(remembered))
        seen = {c for c in scene.cells if max(c) < grid}
        if seen != remembered:
            self.actor.log(
                "info",
                f"vision sees {len(seen)} block(s) on the pad; the planner remembered {len(remembered)}",
            )
            self._on_pad = seen
        return tuple(sorted(seen))

    def _run(self, build: Build) -> None:
        try:
            result = build.run()
            self._on_pad |= set(build.placed)
            level = "info" if result.ok else "error"
            self.actor.log(level, f"build {result.build_id} ended: {result.error or 'ok'}")
        finally:
            self._busy.release()

    def _refuse(self, request: DesignRequest, error: str) -> BuildAccepted:
        self.actor.log("warning", f"refused build {request.build_id}: {error}")
        return BuildAccepted(build_id=request.build_id, ok=False, error=error)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_argument(parser)
    add_grid_argument(parser)
    parser.add_argument(
        "--replay",
        type=Path,
        default=None,
        metavar="MCAP",
        help="a recording whose LLM answers the replay planner gives back",
    )
    parser.epilog = f"Planners a build can ask for: {', '.join(BACKENDS)}."


def run(actor: Actor, args: argparse.Namespace) -> None:
    try:
        config = load_config(args.planner_config)
    except ConfigError as exc:
        raise SystemExit(f"planner: {exc}") from None
    if args.replay:
        config = msgspec.structs.replace(config, replay=ReplaySettings(file=str(args.replay)))
    journal = Journal(state_dir(actor.site) / "planner.sqlite")
    PlannerActor(actor, config, args.grid, journal).start()
    actor.log("info", "planner ready")
    actor.run_until_stopped()
