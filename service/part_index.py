"""The stored parts' occupancy bits, held in memory for ranking and refreshed when parts change."""

from __future__ import annotations

import threading

import numpy as np
from sqlalchemy.orm import Session

from service.store import repositories
from service.store.repositories import OccupancyTable


class PartIndex:
    """Every stored part's ranking key, read once and reloaded when the parts table changes.

    Each lookup compares the table's (count, max id) with the one it loaded: one cheap query, and
    replicas sharing a Postgres database see each other's writes. A local write also invalidates it.
    """

    def __init__(self, n_bytes: int) -> None:
        self._n_bytes = n_bytes
        self._lock = threading.Lock()
        self._token: tuple[int, int] | None = None
        self._table = OccupancyTable(
            np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros((0, n_bytes), dtype=np.uint8)
        )

    def invalidate(self) -> None:
        with self._lock:
            self._token = None

    def table(self, session: Session) -> OccupancyTable:
        """The current ranking keys, reloaded from the session's database if parts changed."""
        token = repositories.parts_token(session)
        with self._lock:
            if token != self._token:
                self._table = repositories.load_occupancy(session, self._n_bytes)
                self._token = token
            return self._table
