"""`samcli app`: the web app (sam/webapp.py) from an installed package; `python app.py` does the same in a checkout."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Optional

import typer

from .common import user_errors


@user_errors
def app(
    host: str = typer.Option("127.0.0.1", "--host", help="Address to listen on."),
    port: int = typer.Option(int(os.environ.get("GRADIO_SERVER_PORT", 7860)), "--port", help="Port ($GRADIO_SERVER_PORT or 7860)."),
    weights: Optional[Path] = typer.Option(None, "--weights", help="SAM weights: a .safetensors file or a shipped model's name."),
):
    """Serve SAM's web app: two images in, matches and groups side by side (needs the \\[app] extra: gradio)."""
    from sam.io.weights import weights_path

    path = weights_path(weights)  # before gradio's import: a wrong name fails in a moment
    try:
        from sam.webapp import serve
    except ImportError as e:
        raise ValueError(f"the app needs gradio: pip install 'sam-matcher[app]' ({e})") from e
    serve(path, host, port)
