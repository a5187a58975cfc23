"""Persistence: the engine and sessions, the tables, and every query (in `repositories`)."""

from service.store.db import Database

__all__ = ["Database"]
