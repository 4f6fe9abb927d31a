"""Bad input at a command line: one line saying what is wrong, exit code 2."""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

import typer
from rich.console import Console
from rich.markup import escape

from fleet.core.maps import MapError

err = Console(stderr=True)
T = TypeVar("T")


def fail(message: str) -> None:
    """Print ``error: message`` (the user's text escaped: a ``[...]`` in a path is not
    markup) and exit with code 2."""
    err.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)
    raise typer.Exit(2)


def guarded(action: Callable[[], T]) -> T:
    """Run ``action``; bad input becomes a one-line error and exit code 2."""
    try:
        return action()
    except (MapError, ValueError, OSError) as exc:
        fail(str(exc))
        raise  # unreachable: fail raises
