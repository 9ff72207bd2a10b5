"""Persistence: the SQLite store and its migrations, the stage cache and its codec."""
