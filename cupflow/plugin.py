"""cupflow's own FreeFEM plugin, ``cupflow_mumps`` (``plugins/cupflow_mumps.cpp``).

FreeFEM's ``MUMPS_seq`` fixes MUMPS's controls.  ``cupflow_mumps`` is a
small sequential MUMPS interface that takes them from the script
(``lparams``/``dparams`` pairs) and keeps the analysis between matrices of one
sparsity pattern.  cupflow uses it for analysis reuse in the hyperelastic
Newton loop (solver ``mumps-keep``) and for out-of-core factors (``mumps-ooc``:
the factors go to disk in the work folder, so a worker's resident memory
stays about half the in-core peak).

The plugin is compiled once per source and FreeFEM version with ``ff-c++``
(``libfreefem++-dev``) against Debian's sequential MUMPS
(``libmumps-seq-dev``), into ``$CUPFLOW_PLUGIN_DIR`` or
``~/.cache/cupflow/plugins/<hash>/``.  Concurrent workers build it under a
file lock; the finished ``.so`` appears by an atomic rename.
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from cupflow.errors import InstallError
from cupflow.render import SOLVER_PLUGINS

#: The plugin's name, as ``load "cupflow_mumps"`` names it.
NAME = "cupflow_mumps"

#: What the build needs on Debian/Ubuntu.
APT_FIX = "apt-get install -y libfreefem++-dev libmumps-seq-dev"

#: Sequential MUMPS's libraries (Debian's libmumps-seq-dev) and its headers' folder.
MUMPS_LIBS = ("-ldmumps_seq", "-lmumps_common_seq", "-lpord_seq", "-lmpiseq_seq")
MUMPS_INCLUDE = "/usr/include/mumps_seq"

_BUILD_TIMEOUT_S = 600


def source() -> Path:
    """The plugin's C++ source: shipped inside the package, or the checkout's ``plugins/``."""
    here = Path(__file__).resolve().parent
    for folder in (here / "plugins", here.parent / "plugins"):
        path = folder / f"{NAME}.cpp"
        if path.is_file():
            return path
    raise InstallError(f"the plugin source {NAME}.cpp is missing from the cupflow package ({here}).")


def _ffcpp() -> str:
    found = shutil.which("ff-c++")
    if not found:
        raise InstallError(f"ff-c++ (FreeFEM's plugin compiler) was not found on PATH; {APT_FIX}.")
    return found


def _key(src: Path, ffcpp: str) -> str:
    """Hash of the source and the compiler's FreeFEM build: a new one of either gets a new folder."""
    h = hashlib.sha256(src.read_bytes())
    h.update(Path(ffcpp).resolve().read_bytes())
    return h.hexdigest()[:12]


def build_dir() -> Path:
    """Where the built plugin lives: ``$CUPFLOW_PLUGIN_DIR``, else the user's cache, else (a
    home that cannot be written) the temporary folder."""
    env = os.environ.get("CUPFLOW_PLUGIN_DIR")
    if env:
        return Path(env)
    key = _key(source(), _ffcpp())
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "cupflow" / "plugins" / key
    if (cache / f"{NAME}.so").is_file():
        return cache
    try:
        cache.mkdir(parents=True, exist_ok=True)
        if os.access(cache, os.W_OK):
            return cache
    except OSError:
        pass
    return Path(tempfile.gettempdir()) / f"cupflow-plugins-{os.getuid()}" / key


def built() -> Path | None:
    """The built plugin's folder if ``cupflow_mumps.so`` is there, else None (no build)."""
    try:
        folder = build_dir()
    except InstallError:
        return None
    return folder if (folder / f"{NAME}.so").is_file() else None


def ensure() -> Path:
    """The folder holding ``cupflow_mumps.so``, compiling it first if needed.

    Raises InstallError naming what is missing (ff-c++, MUMPS's headers) or
    the compiler's last lines.
    """
    folder = build_dir()
    so = folder / f"{NAME}.so"
    if so.is_file():
        return folder
    ffcpp = _ffcpp()
    if not Path("/usr/include/dmumps_c.h").is_file() or not Path(MUMPS_INCLUDE).is_dir():
        raise InstallError(f"sequential MUMPS's headers (dmumps_c.h, {MUMPS_INCLUDE}) are missing; {APT_FIX}.")
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # another worker may be building it
        if so.is_file():
            return folder
        with tempfile.TemporaryDirectory(dir=folder) as tmp:
            shutil.copy2(source(), Path(tmp) / f"{NAME}.cpp")
            cmd = [ffcpp, f"{NAME}.cpp", f"-I{MUMPS_INCLUDE}", *MUMPS_LIBS]
            try:
                run = subprocess.run(cmd, cwd=tmp, capture_output=True, text=True, timeout=_BUILD_TIMEOUT_S)
            except (OSError, subprocess.TimeoutExpired) as err:
                raise InstallError(f"building the {NAME} plugin failed: {err}") from err
            out = Path(tmp) / f"{NAME}.so"
            if run.returncode != 0 or not out.is_file():
                tail = "\n".join((run.stdout + run.stderr).strip().splitlines()[-15:])
                raise InstallError(f"building the {NAME} plugin failed (ff-c++ exit {run.returncode}):\n{tail}")
            os.replace(out, so)
    return folder


def ensure_for(solver: str) -> None:
    """Build the plugin first if cupflow's ``solver`` name needs it (``mumps-keep``, ``mumps-ooc``)."""
    if SOLVER_PLUGINS.get(solver, ("",))[0] == NAME:
        ensure()
