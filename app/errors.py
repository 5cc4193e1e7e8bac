"""The web app's own exceptions; routes turn them into HTTP status codes."""

from __future__ import annotations


class AppError(Exception):
    """Base class; the message is shown to the client as is."""


class NotFoundError(AppError):
    """No such run or proposal (404)."""


class AlreadyDecidedError(AppError):
    """The proposal already has a decision (409)."""


class NotShownError(AppError):
    """A decision on a proposal no person was shown, or sent sooner after it was shown than a
    person could have looked at it (409)."""


class AccountError(AppError):
    """An overseer name that is malformed, or an unknown role (422)."""


class AccountExistsError(AccountError):
    """An overseer name that is taken (409)."""


class RunFinishedError(AppError):
    """The run has ended (finished, failed or cancelled): nothing more to cancel or decide (409)."""


class NothingToTakeBackError(AppError):
    """A person asked to take back a decision where none of theirs can be (409)."""


class UnknownActionError(AppError):
    """An external client named an action its env does not have (422)."""
