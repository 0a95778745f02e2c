"""The ``cupflow`` command line: thin click commands over the library.

Each command parses its options, makes one library call and turns a
:class:`cupflow.errors.CupflowError` into a one-paragraph message (exit 1).
Commands live in one module each and register themselves here.
"""

from __future__ import annotations

import click

from cupflow.version import __version__


def _versions() -> str:
    from cupflow.freefem.tools import freefem_version_or_none, gmsh_version

    ff = freefem_version_or_none() or "not found"
    return f"cupflow {__version__}, FreeFEM {ff}, gmsh {gmsh_version()}"


def _print_version(ctx: click.Context, _param: click.Parameter, value: bool) -> None:
    if not value or ctx.resilient_parsing:
        return
    click.echo(_versions())
    ctx.exit()


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.option(
    "--version",
    is_flag=True,
    expose_value=False,
    is_eager=True,
    callback=_print_version,
    help="Show cupflow's, FreeFEM's and gmsh's versions and exit.",
)
def main() -> None:
    """Design soft positive-pressure suction cups: geometry, FreeFEM solves, results.

    \b
    Example:
        cupflow solve --preset design1 --loads 2,9,16
    """


def _register() -> None:
    for mod in ("designs", "solve", "envelope", "pull", "doctor", "sweep", "results", "plots", "study"):
        try:
            __import__(f"cupflow.cli.{mod}")
        except ModuleNotFoundError as err:
            if err.name != f"cupflow.cli.{mod}":
                raise


_register()
