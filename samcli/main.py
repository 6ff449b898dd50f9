"""`samcli`: the SAM command line. Each command group lives in its own module and calls `sam`."""
from __future__ import annotations

import typer

from . import match, prepare, train

app = typer.Typer(help="SAM: scene-aware feature matching.", no_args_is_help=True, pretty_exceptions_enable=False)
app.add_typer(prepare.app, name="prepare")
app.command("train")(train.train)
app.command("match")(match.match)

eval_app = typer.Typer(help="Evaluate matchers: homography, hpatches, pose, efficiency.", no_args_is_help=True)
app.add_typer(eval_app, name="eval")


def _not_built(name: str):
    def command():
        """Not built yet."""
        from .common import fail

        fail(f"'samcli {name}' is not built yet")

    command.__doc__ = f"(not built yet) {name}"
    return command


for _name in ("homography", "hpatches", "pose", "efficiency"):
    eval_app.command(_name)(_not_built(f"eval {_name}"))
for _name in ("match-pairs", "ablation", "bench"):
    app.command(_name)(_not_built(_name))


def main():
    app()


if __name__ == "__main__":
    main()
