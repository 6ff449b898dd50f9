"""Shared CLI plumbing: one-line errors instead of tracebacks, a console, progress bars, SIGTERM handling."""
from __future__ import annotations

import functools
import os
import signal
import sys
from pathlib import Path

import typer
from rich.console import Console
from rich.text import Text

from sam.cancel import Cancelled, cancel_requested, check_cancelled, request_cancel

RESIZE_HELP = ("Long side (px) images are extracted at (default: the features' matching size: ALIKED resizes every "
               "image to 1024, up or down, as LightGlue's extract() does; XFeat and SuperPoint downscale larger images "
               "to 1024, SIFT to 1600; 0: the original size, downscaled only above 2000 px).")

DETECTION_THRESHOLD_HELP = ("Score threshold of the learned detectors (default: each one's, ALIKED 0.2 as LightGlue's; "
                            "ALIKED 0: the strongest --max-keypoints, as many in every image).")

# markup off: printed text holds paths and messages, and rich would read '[onnx]' or 'img[1].png' as style tags and
# drop them; a styled label goes through `labelled`
console = Console(stderr=False, markup=False)
err_console = Console(stderr=True, markup=False)

# Errors a user can cause; anything else is a bug and keeps its traceback.
USER_ERRORS = (FileNotFoundError, FileExistsError, ValueError, KeyError, OSError, RuntimeError)


# SIGTERM, raised in the main process so that `finally` blocks run (temporary files are removed).
Terminated = Cancelled


def _on_sigterm(signum, frame):
    if os.getpid() != _MAIN_PID:  # a forked worker: die as usual, quietly
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        os.kill(os.getpid(), signal.SIGTERM)
        return
    request_cancel()  # if the exception below is swallowed, the loops and atomic writes still stop on the flag
    raise Terminated()


_MAIN_PID = os.getpid()


def install_signal_handlers() -> None:
    """SIGTERM -> Terminated in the main process (one line 'terminated', exit 143, no half-written files)."""
    global _MAIN_PID
    _MAIN_PID = os.getpid()
    signal.signal(signal.SIGTERM, _on_sigterm)


def labelled(label: str, text, style: str = "yellow", to: Console = err_console, **print_kwargs) -> None:
    """'label: text' on stderr (or `to`), only the label styled; the text is printed as it is."""
    to.print(Text.assemble((f"{label}:", style), " ", str(text)), **print_kwargs)


def fail(message: str, code: int = 1):
    labelled("error", message, "bold red", highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def error_message(e: BaseException) -> str:
    """One line for an expected error: OSError as 'reason: path', KeyError as 'missing key K'."""
    if isinstance(e, OSError) and e.strerror and e.filename is not None:  # '[Errno 20] Not a directory: 'x'' -> ...
        msg = f"{e.strerror}: {e.filename}"
    else:
        msg = str(e) or e.__class__.__name__
        if isinstance(e, KeyError):
            msg = f"missing key {msg}"
    lines = [line for line in msg.splitlines() if line.strip()]
    return lines[0] if lines else e.__class__.__name__


def user_errors(fn):
    """Turn expected failures (bad paths, bad files, bad values) into one line on stderr and exit 1;
    Ctrl-C / SIGTERM into 'interrupted' / 'terminated' and exit 130 / 143."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            result = fn(*args, **kwargs)
            check_cancelled()  # a stop request whose exception was lost still ends as 'terminated', exit 143
            return result
        except typer.Exit:
            if cancel_requested():
                err_console.print("terminated")
                sys.exit(143)
            raise
        except KeyboardInterrupt:
            err_console.print("interrupted")
            sys.exit(130)
        except Terminated:
            err_console.print("terminated")
            sys.exit(143)
        except Exception as e:
            if cancel_requested():  # a stop whose exception C code turned into another (h5py: TypeError in a write)
                err_console.print("terminated")
                sys.exit(143)
            if isinstance(e, USER_ERRORS):
                fail(error_message(e))
            raise

    return wrapper


def progress_bar(**kwargs):
    """A rich progress bar on stderr; when the block fails it disappears, so the error stays the only line."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    class _Progress(Progress):
        def __exit__(self, exc_type, exc, tb):
            if exc_type is not None:
                self.live.transient = True
            return super().__exit__(exc_type, exc, tb)

    return _Progress(TextColumn("{task.description}", style="bold", markup=False), BarColumn(), MofNCompleteColumn(),
                     TextColumn("{task.fields[info]}", markup=False),
                     TimeElapsedColumn(), TimeRemainingColumn(), console=err_console, **kwargs)


def sweep_report_path(out: Path, theta: float) -> Path:
    """Where --sweep-reports writes θ's report: beside --out, e.g. pose.json -> pose.theta0.15.json."""
    return out.with_name(f"{out.stem}.theta{theta:g}.json")


def parse_thetas(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(t) for t in text.split(",") if t.strip())
    except ValueError:
        raise ValueError(f"--thetas takes numbers joined by commas (e.g. 0.25,0.3,0.4), not '{text}'") from None
