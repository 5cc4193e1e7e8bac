"""Overseer accounts: each person has a name, a role and a token of their own.

The token is shown once, when the account is made, and only its SHA-256 is stored (tokens are 32
random bytes, so a fast hash is enough: there is nothing to guess). `OVERSEER_TOKEN` is the admin's
token and has no row. Revoking an account ends its API access and its browser sessions at once.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
from dataclasses import dataclass

from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.core.db import write_session
from app.errors import AccountError, AccountExistsError, NotFoundError
from app.models import NAME_RE, NAME_RULE, ROLES, Account, utcnow
from app.settings import Settings

ADMIN = "admin"


@dataclass(frozen=True)
class Identity:
    """Who is calling: a person's name and role."""

    name: str
    role: str

    @property
    def is_admin(self) -> bool:
        return self.role == "admin"


def token_hash(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def is_admin_token(settings: Settings, token: str) -> bool:
    """Whether `token` is `OVERSEER_TOKEN` (compared in constant time)."""
    assert settings.token is not None, "create_app() always fills the token"
    return hmac.compare_digest(token.encode(), settings.token.encode())


def identify(session: Session, settings: Settings, token: str) -> Identity | None:
    """The person a token belongs to, or None (unknown or revoked)."""
    if is_admin_token(settings, token):
        return Identity(ADMIN, "admin")
    row = session.scalar(
        select(Account).where(Account.token_hash == token_hash(token), Account.revoked_at.is_(None))
    )
    return None if row is None else Identity(row.name, row.role)


def check_name(name: str) -> str:
    if not NAME_RE.fullmatch(name):
        raise AccountError(f"overseer name {name!r} is not accepted: {NAME_RULE}")
    if name == ADMIN:  # a well-formed name, taken (409 like any other)
        raise AccountExistsError(
            f"overseer name {name!r} is not accepted: 'admin' is the OVERSEER_TOKEN holder"
        )
    return name


def add_overseer(url: str, name: str, role: str = "overseer") -> str:
    """Makes an account and returns its token (the only time it is shown)."""
    check_name(name)
    if role not in ROLES:
        raise AccountError(f"role {role!r} is not one of {', '.join(ROLES)}")
    token = secrets.token_urlsafe(32)
    try:
        with write_session(url) as session:
            session.add(Account(name=name, role=role, token_hash=token_hash(token)))
    except IntegrityError:
        raise AccountExistsError(f"an overseer named {name!r} exists already") from None
    return token


def list_overseers(session: Session) -> list[Account]:
    return list(session.scalars(select(Account).order_by(Account.name)))


def revoke_overseer(url: str, name: str) -> None:
    with write_session(url) as session:
        row = session.scalar(select(Account).where(Account.name == name))
        if row is None:
            raise NotFoundError(f"no overseer named {name!r}")
        row.revoked_at = row.revoked_at or utcnow()
