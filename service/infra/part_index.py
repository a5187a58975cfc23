"""The stored parts' occupancy bits, held in memory for ranking and grown as parts are added.

A lookup asks the database for the largest part id (one index probe, no COUNT) and reads only the
rows it has not seen. Postgres may commit ids out of order, so each growth re-reads the ids of the
last RECENT_IDS parts below the largest id it has and adds any it missed. Deletes made here are
forgotten at once; a part deleted through another replica is forgotten the first time a query finds
it gone (service.app.transfers), so a replica ranks at most one query against a stale part.
"""

from __future__ import annotations

import threading

import numpy as np
from sqlalchemy.orm import Session

from service.store import repositories
from service.store.repositories import OccupancyTable

# How far below the largest loaded id a growth looks again for rows committed late.
RECENT_IDS = 1000


class PartIndex:
    """Every stored part's ranking key, read once and then grown incrementally."""

    def __init__(self, n_bytes: int) -> None:
        self._n_bytes = n_bytes
        self._lock = threading.Lock()
        self._table = _empty(n_bytes)
        self._spare = _empty(n_bytes)  # the arrays self._table is the head of, with room to grow
        self._top = 0  # largest part id loaded

    def invalidate(self) -> None:
        """Reload everything at the next lookup."""
        with self._lock:
            self._table, self._spare, self._top = _empty(self._n_bytes), _empty(self._n_bytes), 0

    def forget(self, part_ids: set[int] | list[int]) -> None:
        """Drop parts known to be deleted."""
        if not part_ids:
            return
        with self._lock:
            keep = ~np.isin(self._table.part_ids, np.fromiter(part_ids, dtype=np.int64))
            if not keep.all():
                self._table = self._spare = _take(self._table, keep)

    def forget_object(self, object_id: int) -> None:
        with self._lock:
            keep = self._table.object_ids != object_id
            if not keep.all():
                self._table = self._spare = _take(self._table, keep)

    def table(self, session: Session) -> OccupancyTable:
        """The current ranking keys, grown by the parts stored since the last lookup."""
        top = repositories.max_part_id(session)
        with self._lock:
            if top > self._top:
                start = 0 if self._top == 0 else max(0, self._top - RECENT_IDS)
                known = self._table.part_ids[self._table.part_ids > start]
                new = repositories.load_occupancy(session, self._n_bytes, after_id=start, skip=known)
                self._grow(new)
                self._top = top
            return self._table

    def _grow(self, new: OccupancyTable) -> None:
        """Append new rows in place when they all come after the loaded ones (the usual case): no copy
        of the table, whose rows in use are never written again; merge by id otherwise."""
        n, k = len(self._table.part_ids), len(new.part_ids)
        if k == 0:
            return
        if n and new.part_ids[0] < self._table.part_ids[-1]:  # a late commit below the loaded ids
            self._table = _concatenate(self._table, new)
            self._spare = self._table
            return
        if n + k > len(self._spare.part_ids) or self._table.bits.base is not self._spare.bits:
            capacity = max(n + k, int(1.25 * (n + k)) + 1024)
            self._spare = OccupancyTable(
                np.empty(capacity, dtype=np.int64),
                np.empty(capacity, dtype=np.int64),
                np.empty((capacity, self._n_bytes), dtype=np.uint8),
            )
            if n:
                _write(self._spare, 0, self._table)
        _write(self._spare, n, new)
        self._table = _head(self._spare, n + k)


def _write(into: OccupancyTable, at: int, rows: OccupancyTable) -> None:
    k = len(rows.part_ids)
    into.part_ids[at : at + k], into.object_ids[at : at + k], into.bits[at : at + k] = (
        rows.part_ids,
        rows.object_ids,
        rows.bits,
    )


def _head(table: OccupancyTable, n: int) -> OccupancyTable:
    return OccupancyTable(table.part_ids[:n], table.object_ids[:n], table.bits[:n])


def _empty(n_bytes: int) -> OccupancyTable:
    none = np.zeros(0, dtype=np.int64)
    return OccupancyTable(none, none, np.zeros((0, n_bytes), dtype=np.uint8))


def _take(table: OccupancyTable, keep: np.ndarray) -> OccupancyTable:
    return OccupancyTable(table.part_ids[keep], table.object_ids[keep], table.bits[keep])


def _concatenate(a: OccupancyTable, b: OccupancyTable) -> OccupancyTable:
    if len(b.part_ids) == 0:
        return a
    ids = np.concatenate([a.part_ids, b.part_ids])
    order = np.argsort(ids, kind="stable")  # by id, as a full load gives them
    return OccupancyTable(
        ids[order],
        np.concatenate([a.object_ids, b.object_ids])[order],
        np.concatenate([a.bits, b.bits])[order],
    )
