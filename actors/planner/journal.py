"""The planner's write-ahead journal, in SQLite: each build's request, its plans, each action as
it is sent and as it lands, and the blocks on the pad. A restarted planner reads it back and
resumes the builds that were running, and knows the pad as it was left."""

from __future__ import annotations

import json
import sqlite3
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from llmdrone.schemas import codec
from llmdrone.schemas.messages import BuildResult, Cell, DesignRequest, Plan

_SCHEMA = """
CREATE TABLE IF NOT EXISTS builds (
    build_id TEXT PRIMARY KEY, request BLOB, existing TEXT, state TEXT, result BLOB
);
CREATE TABLE IF NOT EXISTS plans (
    build_id TEXT, revision INTEGER, plan BLOB, PRIMARY KEY (build_id, revision)
);
CREATE TABLE IF NOT EXISTS actions (
    build_id TEXT, action_id INTEGER, x INTEGER, y INTEGER, state TEXT, lx INTEGER, ly INTEGER,
    PRIMARY KEY (build_id, action_id)
);
CREATE TABLE IF NOT EXISTS pad (x INTEGER, y INTEGER, PRIMARY KEY (x, y));
"""


@dataclass
class Action:
    action_id: int
    cell: Cell
    state: str
    """sent, landed (landed is where it did), lost (nothing was seen), failed (it placed
    nothing), or blocked (it placed nothing, for something was in the way over its cell)."""
    landed: Cell | None = None


@dataclass
class Unfinished:
    """A build that was running when the planner stopped."""

    request: DesignRequest
    existing: tuple[Cell, ...]
    plans: list[Plan] = field(default_factory=list)
    actions: list[Action] = field(default_factory=list)


class Journal:
    def __init__(self, path: Path) -> None:
        self._db = sqlite3.connect(path, check_same_thread=False, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.executescript(_SCHEMA)
        self._lock = threading.Lock()

    def _do(self, sql: str, *args: object) -> list[tuple[Any, ...]]:
        with self._lock:
            return self._db.execute(sql, args).fetchall()

    def begin(self, request: DesignRequest, existing: tuple[Cell, ...]) -> None:
        self._do(
            "INSERT OR REPLACE INTO builds VALUES (?, ?, ?, 'running', NULL)",
            request.build_id,
            codec.encode(request),
            json.dumps([list(c) for c in existing]),
        )

    def plan(self, plan: Plan) -> None:
        self._do(
            "INSERT OR REPLACE INTO plans VALUES (?, ?, ?)", plan.build_id, plan.revision, codec.encode(plan)
        )

    def sent(self, build_id: str, action_id: int, cell: Cell) -> None:
        self._do(
            "INSERT OR REPLACE INTO actions VALUES (?, ?, ?, ?, 'sent', NULL, NULL)",
            build_id,
            action_id,
            *cell,
        )

    def landed(self, build_id: str, action_id: int, cell: Cell) -> None:
        self._do(
            "UPDATE actions SET state = 'landed', lx = ?, ly = ? WHERE build_id = ? AND action_id = ?",
            *cell,
            build_id,
            action_id,
        )
        self._do("INSERT OR IGNORE INTO pad VALUES (?, ?)", *cell)

    def failed(self, build_id: str, action_id: int, blocked: bool = False) -> None:
        """An action that placed nothing: a restart does not take it for one in flight, and, when
        its cell was blocked, plans around that cell again."""
        self._do(
            "UPDATE actions SET state = ? WHERE build_id = ? AND action_id = ?",
            "blocked" if blocked else "failed",
            build_id,
            action_id,
        )

    def finish(self, result: BuildResult) -> None:
        state = "done" if result.ok else "failed"
        self._do(
            "UPDATE builds SET state = ?, result = ? WHERE build_id = ?",
            state,
            codec.encode(result),
            result.build_id,
        )

    def status(self, build_id: str) -> tuple[str, BuildResult | None]:
        rows = self._do("SELECT state, result FROM builds WHERE build_id = ?", build_id)
        if not rows:
            return "unknown", None
        state, result = rows[0]
        return state, codec.decode(result, BuildResult) if result is not None else None

    def pad(self) -> set[Cell]:
        return {(x, y) for x, y in self._do("SELECT x, y FROM pad")}

    def clear_pad(self) -> None:
        """Forget the blocks on the pad: a new sim starts with none."""
        self._do("DELETE FROM pad")

    def unfinished(self) -> list[Unfinished]:
        builds = []
        for build_id, request, existing in self._do(
            "SELECT build_id, request, existing FROM builds WHERE state = 'running'"
        ):
            cells = tuple((x, y) for x, y in json.loads(existing))
            build = Unfinished(codec.decode(request, DesignRequest), cells)
            build.plans = [
                codec.decode(p, Plan)
                for (p,) in self._do("SELECT plan FROM plans WHERE build_id = ? ORDER BY revision", build_id)
            ]
            for action_id, x, y, state, lx, ly in self._do(
                "SELECT action_id, x, y, state, lx, ly FROM actions WHERE build_id = ? ORDER BY action_id",
                build_id,
            ):
                landed = (lx, ly) if lx is not None else None
                build.actions.append(Action(action_id, (x, y), state, landed))
            builds.append(build)
        return builds
