"""SAM in the browser: `python app.py [--host 127.0.0.1] [--port 7860] [--weights W]` in a checkout, or
`samcli app` wherever the package is installed (both call sam.webapp.serve).

A thin Gradio front end over the library (sam.matching.Matcher, sam.viz); the page and its handler live
in sam/webapp.py. The match is also an API endpoint:
    gradio_client.Client(url).predict(handle_file(a), handle_file(b), api_name="/match")
Works offline: analytics off, fonts served by the app, no share link.
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import sys
from pathlib import Path

os.environ.setdefault("GRADIO_ANALYTICS_ENABLED", "False")  # before gradio is imported

# = sam.io.weights.DEFAULT_WEIGHTS, found without importing sam (torch): a missing file fails in a moment
DEFAULT_WEIGHTS = Path(importlib.util.find_spec("sam").origin).parent / "weights" / "sam_aliked.safetensors"


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python app.py", description="SAM feature matching in the browser (Gradio).")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=int(os.environ.get("GRADIO_SERVER_PORT", 7860)),
                   help="port (default $GRADIO_SERVER_PORT or 7860)")
    p.add_argument("--weights", type=Path, default=DEFAULT_WEIGHTS,
                   help=f"SAM weights: a .safetensors file or a shipped model's name, sam_aliked or sam_sift (default {DEFAULT_WEIGHTS})")
    return p.parse_args(argv)


def main(argv=None) -> None:
    args = parse_args(argv)
    try:
        if not args.weights.is_file():  # checked before gradio's import: fails in a moment
            if args.weights == DEFAULT_WEIGHTS:
                raise FileNotFoundError(f"weights not found: {args.weights} (not shipped? pass --weights PATH)")
            from sam.io.weights import weights_path

            args.weights = weights_path(args.weights)  # a shipped model's name, or one line naming them
        from sam.webapp import serve

        serve(args.weights, args.host, args.port)
    except (FileNotFoundError, ValueError, OSError) as e:
        print(f"error: {str(e).splitlines()[0] if str(e) else e.__class__.__name__}", file=sys.stderr)
        sys.exit(1)
    except KeyboardInterrupt:
        sys.exit(130)


if __name__ == "__main__":
    main()
