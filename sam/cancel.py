"""Cooperative cancellation: a stop request (the CLI's SIGTERM handler makes one) that the long loops of
prepare, match-pairs, train and eval honour between units of work, and that no atomic write commits past.

The CLI's handler also raises at once; the flag is what still stops the work when that exception is lost (a
signal arriving inside code that swallows exceptions, e.g. a C callback), so a stopped job never ends with exit 0
and a committed output.
"""
from __future__ import annotations


class Cancelled(BaseException):
    """The work was asked to stop (BaseException: `except Exception` blocks do not swallow it)."""


_requested = [False]


def request_cancel() -> None:
    _requested[0] = True


def reset_cancel() -> None:
    _requested[0] = False


def cancel_requested() -> bool:
    return _requested[0]


def check_cancelled() -> None:
    """Raise Cancelled when a stop was requested; call between units of work."""
    if _requested[0]:
        raise Cancelled()
