"""Alembic environment: metadata from `app.models`, URL from the settings (or the caller)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from logging.config import fileConfig

from alembic import context
from sqlalchemy import Connection

from app.core.db import get_engine
from app.models import Base
from app.settings import get_settings

config = context.config
if config.config_file_name is not None:
    fileConfig(config.config_file_name, disable_existing_loggers=False)

target_metadata = Base.metadata


def _url() -> str:
    # `app.core.db.upgrade_database` passes its URL; the `alembic` command line uses the settings.
    return config.get_main_option("sqlalchemy.url") or get_settings().database_url


def run_migrations_offline() -> None:
    context.configure(
        url=_url(), target_metadata=target_metadata, literal_binds=True, render_as_batch=True
    )
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    # The app's engine, so migrations see the same WAL mode and busy timeout as the server.
    engine = get_engine(_url()).execution_options(sqlite_immediate=True)
    with engine.connect() as connection:
        context.configure(
            connection=connection, target_metadata=target_metadata, render_as_batch=True
        )
        with _foreign_keys_off(connection):
            with context.begin_transaction():
                context.run_migrations()


@contextmanager
def _foreign_keys_off(connection: Connection) -> Iterator[None]:
    """SQLite's foreign keys off while migrating, back on after.

    A batch operation rebuilds a table (copy, drop, rename), and with foreign keys on, dropping
    `runs` deletes every row that references it (`ON DELETE CASCADE`). The pragma is a no-op inside
    a transaction, so it is set on the DBAPI connection, which runs in autocommit.
    """
    if connection.dialect.name != "sqlite":
        yield
        return
    dbapi = connection.connection.driver_connection
    dbapi.execute("PRAGMA foreign_keys=OFF")
    try:
        yield
        problems = dbapi.execute("PRAGMA foreign_key_check").fetchall()
        assert not problems, f"the migration left rows with dangling references: {problems}"
    finally:
        dbapi.execute("PRAGMA foreign_keys=ON")


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
