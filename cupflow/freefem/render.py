"""FreeFEM scripts from Jinja2 templates, with nothing unchecked in them.

The templates hold no arithmetic: Python computes every number, and a value can
reach the script only through one of the filters below, each of which checks
it (the environment's ``finalize`` refuses any ``{{ value }}`` printed without
one).  Numbers go through ``num`` (full precision, finite reals only), names
through ``ident`` (a whitelist), file names through ``fname`` (a plain relative
name such as ``mesh.msh``: FreeFEM runs with its work folder as cwd, so no user
path ever reaches a script).

Templates are looked up in a user's folder first (``templates=``, e.g. the
``--templates`` option), then in the packaged ones.  The canonical files live
in the top-level ``templates/`` folder of the source tree; ``cupflow/templates``
is a symlink to it, which setuptools follows when it builds a wheel, so a plain
``pip install .`` ships real copies as package data.
"""

from __future__ import annotations

import functools
import math
import os
import re
from pathlib import Path
from typing import Any

import jinja2

from cupflow.errors import RenderError
from cupflow.model.labels import SURFACES, VOLUMES
from cupflow.version import MODEL_VERSION, __version__

#: Templates cupflow renders (a user folder may override any of them).
TEMPLATES = ("linear.edp", "hyperelastic.edp")


#: Names a template may print: FreeFEM plugins, elements, solvers.
KNOWN_NAMES = frozenset(
    {
        "MUMPS_seq",
        "UMFPACK64",
        "cupflow_mumps",
        "p2p1",
        "p2",
        "mumps",
        "mumps-keep",
        "mumps-ooc",
        "mumps-single",
        "mumps-single-ooc",
        "mumps-blr-ooc",
        "umfpack64",
    }
)


#: File names inside a work folder that the scripts read and write.
MESH_FILE = "mesh.msh"


RESULT_FILE = "result.txt"


VTU_CHANNEL = "u_channel.vtu"


VTU_CHAMBER = "u_chamber.vtu"


_FILE_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,99}$")


_TOKEN_RE = re.compile(r"^[A-Za-z0-9_.+-]{1,64}$")


class _Checked(str):
    """Text a filter has checked: the only kind ``finalize`` lets through."""


def packaged_templates() -> Path:
    """The folder of the templates shipped with cupflow."""
    here = Path(__file__).resolve().parent
    for folder in (here / "templates", here.parent / "templates"):
        if (folder / "base.edp").is_file():
            return folder
    raise RenderError(f"cupflow's templates are missing (looked in {here / 'templates'}); reinstall cupflow.")


def _defined(value: Any) -> None:
    """A missing value reaches a filter as Undefined: fail as StrictUndefined would."""
    if isinstance(value, jinja2.Undefined):
        value._fail_with_undefined_error()


def num(value: Any) -> str:
    """A finite real number with full precision (``repr``); anything else is refused."""
    _defined(value)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise RenderError(f"{value!r} ({type(value).__name__}) is not a real number and cannot go into a script.")
    v = float(value)
    if not math.isfinite(v):
        raise RenderError(f"{value!r} is not finite and cannot go into a script.")
    return _Checked(repr(v))


def int01(value: Any) -> str:
    """A boolean (or 0/1) as FreeFEM's 1/0."""
    _defined(value)
    if isinstance(value, bool) or (isinstance(value, int) and value in (0, 1)):
        return _Checked("1" if value else "0")
    raise RenderError(f"{value!r} is not a boolean.")


def label(value: Any) -> str:
    """A surface label of :mod:`cupflow.model.labels`."""
    _defined(value)
    if isinstance(value, bool) or not isinstance(value, int) or value not in SURFACES.values():
        raise RenderError(f"{value!r} is not a surface label; allowed: {sorted(SURFACES.values())}.")
    return _Checked(str(value))


def region(value: Any) -> str:
    """A volume (region) label of :mod:`cupflow.model.labels`."""
    _defined(value)
    if isinstance(value, bool) or not isinstance(value, int) or value not in VOLUMES.values():
        raise RenderError(f"{value!r} is not a volume label; allowed: {sorted(VOLUMES.values())}.")
    return _Checked(str(value))


def labels(values: Any) -> str:
    """A comma-separated list of surface labels."""
    _defined(values)
    if isinstance(values, (str, bytes)) or not hasattr(values, "__iter__"):
        raise RenderError(f"{values!r} is not a list of labels.")
    return _Checked(", ".join(label(v) for v in values))


def ints(values: Any) -> str:
    """A comma-separated list of integers."""
    _defined(values)
    if isinstance(values, (str, bytes)) or not hasattr(values, "__iter__"):
        raise RenderError(f"{values!r} is not a list of integers.")
    out = []
    for v in values:
        if isinstance(v, bool) or not isinstance(v, int) or abs(v) > 2**31 - 1:
            raise RenderError(f"{v!r} is not a 32-bit integer.")
        out.append(str(v))
    return _Checked(", ".join(out))


def ident(value: Any, quote: bool = False) -> str:
    """A known name (plugin, element, solver), optionally in double quotes."""
    _defined(value)
    if not isinstance(value, str) or value not in KNOWN_NAMES:
        raise RenderError(f"{value!r} is not a name a script may contain; allowed: {', '.join(sorted(KNOWN_NAMES))}.")
    return _Checked(f'"{value}"' if quote else value)


def fname(value: Any, quote: bool = True) -> str:
    """A plain file name inside the work folder (no folders, no leading '-' or '.')."""
    _defined(value)
    if not isinstance(value, str) or not _FILE_RE.match(value) or ".." in value:
        raise RenderError(
            f"{value!r} is not a plain file name (letters, digits, '_', '-', '.', no folders); "
            "scripts only name files in their own work folder."
        )
    return _Checked(f'"{value}"' if quote else value)


def token(value: Any) -> str:
    """A version-like token for comments and headers (letters, digits, ``_.+-``)."""
    _defined(value)
    if not isinstance(value, str) or not _TOKEN_RE.match(value):
        raise RenderError(f"{value!r} is not a plain token.")
    return _Checked(value)


FILTERS = {
    "num": num,
    "int01": int01,
    "label": label,
    "region": region,
    "labels": labels,
    "ints": ints,
    "ident": ident,
    "fname": fname,
    "token": token,
}


def _finalize(value: Any) -> Any:
    if isinstance(value, _Checked):
        return value
    raise RenderError(
        f"{value!r} was printed into a script without a checking filter (use one of {', '.join(FILTERS)})."
    )


def environment(templates: str | os.PathLike[str] | None = None) -> jinja2.Environment:
    """A strict Jinja2 environment: the user's folder first, then the packaged templates.

    One environment per folder for the process's life: compiling the templates was
    about 45 ms of a screening design's 1.1 s.  Its loader checks each template's
    modification time when it is asked for, so an edited template is compiled again.
    """
    folder = None
    if templates is not None:
        path = Path(templates)
        if not path.is_dir():
            raise RenderError(f"templates folder {str(path)!r} does not exist.")
        folder = str(path.resolve())
    return _environment(folder)


@functools.lru_cache(maxsize=8)
def _environment(folder: str | None) -> jinja2.Environment:
    search = [] if folder is None else [folder]
    search.append(str(packaged_templates()))
    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader(search),
        undefined=jinja2.StrictUndefined,
        finalize=_finalize,
        autoescape=False,
        keep_trailing_newline=True,
        trim_blocks=True,
        lstrip_blocks=True,
    )
    env.filters.update(FILTERS)
    return env


def render(name: str, context: dict[str, Any], templates: str | os.PathLike[str] | None = None) -> str:
    """Render template ``name`` with ``context``; any problem is a :class:`RenderError`."""
    if name not in TEMPLATES:
        raise RenderError(f"template {name!r} is unknown; pick one of {', '.join(TEMPLATES)}.")
    ctx = {"cupflow_version": __version__, "model_version": MODEL_VERSION, "template_name": name, **context}
    try:
        return environment(templates).get_template(name).render(**ctx)
    except RenderError:
        raise
    except jinja2.UndefinedError as err:
        raise RenderError(f"template {name}: a value is missing: {err.message}") from err
    except jinja2.TemplateError as err:
        lineno = getattr(err, "lineno", None)
        where = f" line {lineno}" if lineno else ""
        raise RenderError(f"template {name}{where}: {err}") from err


def substrate_context(slab_factor: float = 1.0) -> dict[str, Any]:
    """The values of ``substrate.edp`` (included by each fidelity's template).

    ``slab_factor`` is the soft slab's modulus over the body's
    (:attr:`cupflow.model.design.Substrate.stiffness_factor`); it has no effect on a
    mesh without a slab region.
    """
    num(slab_factor)
    if not slab_factor > 0:
        raise RenderError(f"slab stiffness factor {slab_factor!r} must be positive.")
    return {
        "slab_factor": float(slab_factor),
        "body_region": VOLUMES["body"],
        "slab_region": VOLUMES["slab"],
        "slab_bottom": SURFACES["slab_bottom"],
    }
