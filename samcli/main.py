"""`samcli`: the SAM command line. Each command group lives in its own module and calls `sam`."""
from __future__ import annotations

import typer

from . import ablation, app as app_cli, bench, match, match_pairs, prepare, release, train
from . import eval as eval_cli
from . import eval_compare, eval_image_pairs, eval_pose
from . import export as export_cli, pairs as pairs_cli, reconstruct

app = typer.Typer(help="SAM: scene-aware feature matching.", no_args_is_help=True, pretty_exceptions_enable=False)


def _print_version(value: bool):
    if value:
        import torch

        from sam import __version__

        from .common import console

        console.print(f"samcli {__version__} (sam-matcher; torch {torch.__version__})")
        raise typer.Exit()


@app.callback()
def _root(version: bool = typer.Option(False, "--version", callback=_print_version, is_eager=True,
                                       help="Print the version and exit.")):
    """SAM: scene-aware feature matching."""


app.add_typer(prepare.app, name="prepare")
app.command("train")(train.train)
app.command("match")(match.match)
app.command("match-pairs")(match_pairs.match_pairs)
app.command("pairs")(pairs_cli.pairs)
app.command("reconstruct")(reconstruct.reconstruct)

eval_app = typer.Typer(help="Evaluate matchers: homography, hpatches, pose, efficiency; compare reports.", no_args_is_help=True)
app.add_typer(eval_app, name="eval")


eval_cli.register(eval_app)  # homography, hpatches, efficiency
eval_app.command("pose")(eval_pose.pose)
eval_app.command("compare")(eval_compare.compare)
eval_app.command("image-pairs")(eval_image_pairs.image_pairs)
app.command("ablation")(ablation.ablation)
app.command("bench")(bench.bench)
app.command("release")(release.release)
app.command("lightglue-start")(release.lightglue_start)
app.command("app")(app_cli.app)
app.add_typer(export_cli.app, name="export")  # samcli export onnx


def main():
    from .common import install_signal_handlers

    install_signal_handlers()  # SIGTERM: clean exit, temporary files removed
    app()


if __name__ == "__main__":
    main()
