"""The work folder a solve runs in: what stays when FreeFEM fails."""

from __future__ import annotations

from pathlib import Path

import pytest

from cupflow.errors import SolveError
from cupflow.freefem.runner import LOG_FILE, Workdir


def _files(root: Path, names: tuple[str, ...]) -> None:
    root.mkdir(parents=True, exist_ok=True)
    for name in names:
        (root / name).write_text(name)


def test_a_failed_solve_keeps_its_logs_and_scripts_in_every_subfolder() -> None:
    """A rim fallback runs in a subfolder: a SolveError there must reach the caller (not an
    error of the clean-up), with the log it names and the script, and without the mesh."""
    kept = ("hyperelastic.edp", LOG_FILE, "result.txt")
    with pytest.raises(SolveError, match="FreeFEM crashed"), Workdir(None) as wd:
        _files(wd, (*kept, "mesh.msh"))
        _files(wd / "rim_fallback", (*kept, "mesh.msh", "u_load0.vtu"))
        raise SolveError("FreeFEM crashed")
    for folder in (wd, wd / "rim_fallback"):
        assert sorted(p.name for p in folder.iterdir() if p.is_file()) == sorted(kept)


def test_a_solve_that_ends_well_leaves_no_temporary_folder() -> None:
    with Workdir(None) as wd:
        _files(wd / "rim_fallback", ("mesh.msh",))
    assert not wd.exists()


def test_a_given_folder_is_the_caller_s(tmp_path: Path) -> None:
    with pytest.raises(SolveError), Workdir(tmp_path / "keep") as wd:
        _files(wd, ("mesh.msh",))
        raise SolveError("FreeFEM crashed")
    assert (tmp_path / "keep" / "mesh.msh").exists()
