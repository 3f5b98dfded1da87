"""What the drone did, in SQLite, so that a restarted drone actor neither flies an action twice
nor forgets which supply slots it has emptied."""

from __future__ import annotations

import sqlite3
import threading
from pathlib import Path

from llmdrone.schemas import codec
from llmdrone.schemas.messages import PlaceResult


class FlightRecord:
    """Each action key's flight goes flying, then releasing just before the block is let go, then
    done (or failed, or aborted by a restart). The supply is a counter of slots used."""

    def __init__(self, path: Path) -> None:
        self._db = sqlite3.connect(path, check_same_thread=False, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("CREATE TABLE IF NOT EXISTS flights (key TEXT PRIMARY KEY, state TEXT, result BLOB)")
        self._db.execute(
            "CREATE TABLE IF NOT EXISTS supply (id INTEGER PRIMARY KEY CHECK (id = 0), used INTEGER)"
        )
        self._db.execute("INSERT OR IGNORE INTO supply VALUES (0, 0)")
        self._db.execute("CREATE TABLE IF NOT EXISTS vehicle (name TEXT PRIMARY KEY, value REAL)")
        self._lock = threading.Lock()

    def state(self, key: str) -> tuple[str, PlaceResult | None]:
        with self._lock:
            row = self._db.execute("SELECT state, result FROM flights WHERE key = ?", (key,)).fetchone()
        if row is None:
            return "", None
        return row[0], codec.decode(row[1], PlaceResult) if row[1] else None

    def mark(self, key: str, state: str, result: PlaceResult | None = None) -> None:
        blob = codec.encode(result) if result is not None else None
        with self._lock:
            self._db.execute("INSERT OR REPLACE INTO flights VALUES (?, ?, ?)", (key, state, blob))

    def unfinished(self) -> list[tuple[str, str]]:
        with self._lock:
            return self._db.execute(
                "SELECT key, state FROM flights WHERE state IN ('flying', 'releasing')"
            ).fetchall()

    def remember(self, name: str, value: float) -> None:
        """A fact about the vehicle that outlives this actor: its thrust base, its resting height."""
        with self._lock:
            self._db.execute("INSERT OR REPLACE INTO vehicle VALUES (?, ?)", (name, value))

    def recalled(self, name: str) -> float | None:
        with self._lock:
            row = self._db.execute("SELECT value FROM vehicle WHERE name = ?", (name,)).fetchone()
        return None if row is None else float(row[0])

    def slots_used(self) -> int:
        with self._lock:
            return int(self._db.execute("SELECT used FROM supply").fetchone()[0])

    def use_slot(self) -> None:
        with self._lock:
            self._db.execute("UPDATE supply SET used = used + 1")

    def refill(self) -> None:
        with self._lock:
            self._db.execute("UPDATE supply SET used = 0")
