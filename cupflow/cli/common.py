"""Helpers shared by the commands."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, TypeVar

import click

from cupflow.errors import CupflowError

F = TypeVar("F", bound=Callable[..., Any])


def friendly(func: F) -> F:
    """Turn a CupflowError into a click error: one paragraph, exit code 1, no traceback."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except CupflowError as err:
            raise click.ClickException(str(err)) from err

    return wrapper  # type: ignore[return-value]


def parse_loads(text: str) -> tuple[float, ...]:
    """'2,9,16' -> (2.0, 9.0, 16.0), with a clear error for anything else."""
    out = []
    for part in text.split(","):
        part = part.strip()
        try:
            v = float(part)
        except ValueError:
            raise click.BadParameter(f"{part!r} is not a number; give pressures in kPa like 2,9,16.") from None
        if not (v > 0) or v == float("inf"):
            raise click.BadParameter(f"{part!r}: input pressures must be positive finite kPa.")
        out.append(v)
    if not out:
        raise click.BadParameter("give at least one pressure in kPa, like 2,9,16.")
    return tuple(out)
