"""The ``fgloc`` command line: a thin typer layer over the library.

Each command parses its options, calls one library function and prints with rich. Library errors
(:class:`fgloc.errors.FglocError`) become a one-line message and exit code 2, never a traceback.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Callable

import typer
from rich.console import Console

from fgloc.errors import FglocError

app = typer.Typer(add_completion=False, no_args_is_help=True, help="Visual cooperative localization of a slung magnetometer bird.")
console = Console(stderr=True)


def friendly_errors(command: Callable) -> Callable:
    """Turn fgloc's typed errors into a clear message and exit code 2."""

    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        try:
            return command(*args, **kwargs)
        except FglocError as error:
            console.print(f"[bold red]error:[/] {error}")
            raise typer.Exit(code=2) from error

    return wrapper


@app.callback()
def main() -> None:
    """fgloc: simulate survey flights, extract conics from video, filter and smooth the bird's trajectory."""


@app.command()
def version() -> None:
    """Print the fgloc version."""
    from fgloc import __version__

    typer.echo(__version__)


# Commands are added below, one block per command; keep each block self-contained and small.
