"""`samcli pairs IMAGES OUT.txt --mode exhaustive|sequential|retrieval`: an hloc pairs file from a folder of photos."""
from __future__ import annotations

from pathlib import Path

import typer

from sam.pairs import DEFAULT_NUM_MATCHED, DEFAULT_WINDOW

from .common import console, progress_bar, user_errors

MODE_HELP = "exhaustive (every pair) | sequential (capture order: the sorted names) | retrieval (VLAD of RootSIFT)."
WINDOW_HELP = "sequential: pair each image with the next W."
LOOP_HELP = ("sequential: every N-th image is also paired with its --num-matched most similar images (retrieval) "
             "outside its window; 0: off.")
MATCHED_HELP = "retrieval: the K most similar images per image (and per loop-closure image)."


def stage_progress(bar):
    """A progress callback (stage, done, total) that gives each stage its own bar."""
    tasks = {}

    def progress(stage: str, done: int, total: int):
        if stage not in tasks:
            tasks[stage] = bar.add_task(stage, total=total, info="")
        bar.update(tasks[stage], completed=done, total=total)

    return progress


@user_errors
def pairs(
    images: Path = typer.Argument(..., help="Folder of images (subfolders too); names in the file are relative to it."),
    out: Path = typer.Argument(..., help="Pairs file to write: one 'name0 name1' per line."),
    mode: str = typer.Option("exhaustive", "--mode", help=MODE_HELP),
    window: int = typer.Option(DEFAULT_WINDOW, "--window", help=WINDOW_HELP),
    loop_closures: int = typer.Option(0, "--loop-closures", help=LOOP_HELP),
    num_matched: int = typer.Option(DEFAULT_NUM_MATCHED, "--num-matched", help=MATCHED_HELP),
):
    """Write an hloc pairs file for the images below IMAGES (sorted image list)."""
    from sam.pairs import make_pairs, write_pairs

    with progress_bar() as bar:
        names, found = make_pairs(images, mode, window, loop_closures, num_matched, progress=stage_progress(bar))
    write_pairs(out, found)
    console.print(f"{len(names)} images, {len(found)} {mode} pairs -> {out}")
