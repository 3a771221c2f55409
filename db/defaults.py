"""Which database a command opens when nothing names one: plain constants, no SQLAlchemy, so
that `--help` and the commands that open no database (`config show`) need not import it."""

from __future__ import annotations

DEFAULT_DB_URL = "sqlite:///minsub.db"
DB_ENV = "MINSUB_DB"
"""The environment variable that names the database when `--db` is not given."""
