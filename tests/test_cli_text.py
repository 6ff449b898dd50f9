"""What samcli prints is what it means: rich (Typer's help, the CLI's consoles) reads '[word]' as a style tag and
drops it, which turned `pip install 'sam-matcher[onnx]'` into `pip install 'sam-matcher'` and would cut
'img[1].png' out of an error message."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import click
import typer
from rich.text import Text

from samcli.main import app

ROOT = Path(__file__).resolve().parents[1]


def _help_texts(command, path: str = "samcli"):
    """(where, text) of every help text below `command`: commands' docstrings and every option's help (the
    subcommands are asked for as `samcli --help` asks, since the CLI loads them lazily)."""
    for text in (command.help, command.short_help):
        if text:
            yield path, text
    for param in command.params:
        if getattr(param, "help", None):
            yield f"{path} {param.name}", param.help
    if hasattr(command, "list_commands"):  # a group (Typer's own click classes: not click.Group subclasses)
        ctx = click.Context(command)
        for name in command.list_commands(ctx):
            yield from _help_texts(command.get_command(ctx, name), f"{path} {name}")


def test_every_help_text_survives_rich_markup():
    texts = list(_help_texts(typer.main.get_command(app)))
    assert len(texts) > 200  # every command and option was reached
    eaten = [(where, text) for where, text in texts if Text.from_markup(text).plain != text.replace("\\[", "[")]
    assert not eaten, f"rich would drop a '[...]' from these help texts (escape it as \\\\[): {eaten}"
    # the two that lost their extra before
    assert any("sam-matcher\\[onnx]" in t for _, t in texts) and any("\\[app] extra" in t for _, t in texts)


def _samcli(*args, cwd=ROOT):
    env = {**os.environ, "OMP_NUM_THREADS": "1", "COLUMNS": "250"}
    return subprocess.run([sys.executable, "-m", "samcli.main", *map(str, args)], capture_output=True, text=True,
                          timeout=300, cwd=cwd, env=env)


def test_help_shows_the_install_extras():
    assert "(needs the [app] extra: gradio)" in _samcli("--help").stdout
    assert "'sam-matcher[onnx]'" in _samcli("bench", "--help").stdout


def test_error_names_a_path_with_brackets_as_it_is(tmp_path):
    missing = tmp_path / "[bold]trip[/] img[1].png"
    proc = _samcli("match", missing, ROOT / "assets" / "graf3.png")
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines() == [f"error: image not found: {missing}"]


def test_version_is_the_package_version():
    import re

    import sam

    declared = re.search(r'^version = "([^"]+)"$', (ROOT / "pyproject.toml").read_text(), re.M).group(1)  # no tomllib on 3.10
    proc = _samcli("--version")
    assert proc.returncode == 0 and sam.__version__ == declared
    assert proc.stdout.startswith(f"samcli {declared} (sam-matcher; torch ")
