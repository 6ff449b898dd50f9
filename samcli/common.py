"""Shared CLI plumbing: one-line errors instead of tracebacks, a console, progress bars."""
from __future__ import annotations

import functools
import sys

import typer
from rich.console import Console

console = Console(stderr=False)
err_console = Console(stderr=True)

# Errors a user can cause; anything else is a bug and keeps its traceback.
USER_ERRORS = (FileNotFoundError, FileExistsError, ValueError, KeyError, OSError, RuntimeError)


def fail(message: str, code: int = 1):
    err_console.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def user_errors(fn):
    """Turn expected failures (bad paths, bad files, bad values) into one line on stderr and exit 1."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except typer.Exit:
            raise
        except KeyboardInterrupt:
            err_console.print("interrupted")
            sys.exit(130)
        except USER_ERRORS as e:
            msg = str(e) or e.__class__.__name__
            if isinstance(e, KeyError):
                msg = f"missing key {msg}"
            fail(msg.splitlines()[0] if msg else e.__class__.__name__)

    return wrapper


def progress_bar(**kwargs):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[info]}"),
                    TimeElapsedColumn(), TimeRemainingColumn(), console=err_console, **kwargs)
