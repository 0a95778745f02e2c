"""The external tools a solve needs: FreeFEM, its plugins, BLAS, gmsh.

Discovery only, no solving: :func:`freefem` finds the binary (``$CUPFLOW_FREEFEM``
or ``FreeFem++`` on ``PATH``), its version and its plugin folder, and raises
:class:`~cupflow.errors.InstallError` with the command that fixes it when
something is missing.  :func:`doctor` runs every check and returns the
results without raising (``cupflow doctor`` prints them).

The plugin folder matters because Debian's ``/etc/freefem++.pref`` points at a
folder that does not exist: ``load "msh3"`` fails until ``FF_LOADPATH`` names
the real one (docs/model.md, section 11).
"""

from __future__ import annotations

import functools
import glob
import os
import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

from cupflow.errors import InstallError
from cupflow.freefem import plugin

#: What installs everything a solve needs on Debian/Ubuntu.
APT_FIX = "apt-get install -y freefem++ libfreefem++ libopenblas0-pthread"

#: Plugins the templates load; the folder holding them is the plugin folder.
REQUIRED_PLUGINS = ("msh3", "gmsh", "MUMPS_seq", "UMFPACK64", "iovtk")

#: Folders searched for the plugins after ``$FF_LOADPATH``.
PLUGIN_DIRS = ("/usr/lib/freefem++", "/usr/lib/x86_64-linux-gnu/freefem++", "/usr/local/lib/ff++")

_VERSION_RE = re.compile(r"FreeFem\+\+\s*-?\s*v(?:ersion)?\s*([0-9][0-9.]*)", re.IGNORECASE)


#: the thread counts of every library a FreeFEM child runs, each set to 1: workers run side by
#: side, one a core.  SCOTCH 7 (MUMPS's ordering, and the block low-rank factors' grouping)
#: otherwise starts a thread a core, and its threads' order of arrival changed the factors from
#: run to run: the same script gave other rounding, GMRES paths and refactorisations.
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "SCOTCH_PTHREAD_NUMBER")


@dataclass(frozen=True)
class FreeFem:
    """A usable FreeFEM: the binary, its version and its plugin folder."""

    binary: str
    version: str
    plugin_dir: str

    def env(self, base: dict[str, str] | None = None) -> dict[str, str]:
        """Environment for a FreeFEM child: plugin path set, one thread for every BLAS."""
        env = dict(os.environ if base is None else base)
        parts = [self.plugin_dir]
        own = plugin.built()  # cupflow's own plugin, where it was built
        if own is not None:
            parts.append(str(own))
        old = env.get("FF_LOADPATH", "")
        if old:
            parts.append(old)
        env["FF_LOADPATH"] = ";".join(parts)  # FreeFEM splits its search path on ";"
        for var in THREAD_VARS:
            env[var] = "1"
        return env


@dataclass(frozen=True)
class Check:
    """One line of ``cupflow doctor``."""

    name: str
    ok: bool
    detail: str
    fix: str = ""


# FreeFEM -------------------------------------------------------------------------


def freefem_binary() -> str:
    """The FreeFEM executable: ``$CUPFLOW_FREEFEM`` if set, else ``FreeFem++`` on PATH."""
    override = os.environ.get("CUPFLOW_FREEFEM")
    if override:
        path = shutil.which(override)
        if path is None:
            raise InstallError(
                f"CUPFLOW_FREEFEM = {override!r} is not an executable. Point it at FreeFem++ or unset it."
            )
        return path
    for name in ("FreeFem++", "freefem++"):
        path = shutil.which(name)
        if path:
            return path
    raise InstallError(f"FreeFEM (FreeFem++) is not on PATH. Install it with: {APT_FIX}")


@functools.lru_cache(maxsize=8)
def _version_of(binary: str) -> str:
    """Parse the version from the banner of a tiny script's run (``-- FreeFem++ v4.9``)."""
    with tempfile.TemporaryDirectory(prefix="cupflow-ffver-") as tmp:
        script = Path(tmp) / "version.edp"
        script.write_text('cout << "cupflow-version " << version << endl;\n')
        try:
            proc = subprocess.run(
                [binary, "-nw", "-ns", "version.edp"],
                cwd=tmp,
                capture_output=True,
                text=True,
                timeout=60,
                check=False,
            )
        except (OSError, subprocess.TimeoutExpired) as err:
            raise InstallError(f"could not run {binary}: {err}. Reinstall with: {APT_FIX}") from err
    out = proc.stdout + proc.stderr
    m = _VERSION_RE.search(out)
    if m:
        return m.group(1)
    m = re.search(r"cupflow-version\s+([0-9][0-9.]*)", out)
    if m:
        return m.group(1)
    raise InstallError(f"{binary} ran (exit {proc.returncode}) but printed no version: {out.strip()[-300:]!r}")


def freefem_version(binary: str | None = None) -> str:
    return _version_of(binary or freefem_binary())


def freefem_version_or_none() -> str | None:
    """FreeFEM's version, or None when it is missing or broken (for ``--version``)."""
    try:
        return freefem_version()
    except InstallError:
        return None


def _has_plugins(folder: str | os.PathLike[str]) -> bool:
    return all((Path(folder) / f"{name}.so").is_file() for name in ("msh3", "gmsh"))


def _dpkg_plugin_dirs() -> list[str]:
    dpkg = shutil.which("dpkg")
    if not dpkg:
        return []
    try:
        proc = subprocess.run([dpkg, "-L", "libfreefem++"], capture_output=True, text=True, timeout=20, check=False)
    except (OSError, subprocess.TimeoutExpired):
        return []
    dirs = []
    for line in proc.stdout.splitlines():
        if line.endswith("/msh3.so") and "/mpi/" not in line:
            dirs.append(str(Path(line).parent))
    return dirs


def plugin_dir() -> str:
    """The folder holding ``msh3.so`` and ``gmsh.so`` (``$FF_LOADPATH`` first)."""
    candidates: list[str] = []
    for part in re.split(r"[;:]", os.environ.get("FF_LOADPATH", "")):  # FreeFEM splits on ";"
        if part:
            candidates.append(part)
    candidates.extend(PLUGIN_DIRS)
    candidates.extend(sorted(glob.glob("/usr/lib/ff++/*/lib")))
    candidates.extend(_dpkg_plugin_dirs())
    for folder in candidates:
        if _has_plugins(folder):
            return str(Path(folder))
    raise InstallError(
        "FreeFEM's plugins (msh3.so, gmsh.so) were not found in FF_LOADPATH or "
        f"{', '.join(PLUGIN_DIRS)}; they ship in libfreefem++. Install with: {APT_FIX} "
        "(or set FF_LOADPATH to the folder that holds msh3.so)."
    )


def freefem() -> FreeFem:
    """Everything needed to run FreeFEM, or an InstallError saying how to fix it."""
    binary = freefem_binary()
    return FreeFem(binary=binary, version=freefem_version(binary), plugin_dir=plugin_dir())


# BLAS and gmsh --------------------------------------------------------------------


def blas() -> str | None:
    """The optimised BLAS found (OpenBLAS), or None when only the reference BLAS is there."""
    for folder in ("/usr/lib/x86_64-linux-gnu/openblas-pthread", "/usr/lib/aarch64-linux-gnu/openblas-pthread"):
        if glob.glob(os.path.join(folder, "libblas.so*")):
            return f"OpenBLAS ({folder})"
    ldconfig = shutil.which("ldconfig") or "/sbin/ldconfig"
    try:
        proc = subprocess.run([ldconfig, "-p"], capture_output=True, text=True, timeout=20, check=False)
    except (OSError, subprocess.TimeoutExpired):
        return None
    for line in proc.stdout.splitlines():
        if "libopenblas" in line:
            return f"OpenBLAS ({line.split('=>')[-1].strip()})"
    return None


def gmsh_version() -> str:
    try:
        import gmsh
    except ImportError:
        return "not installed"
    return str(getattr(gmsh, "__version__", "unknown"))


# doctor ---------------------------------------------------------------------------


def _smoke_test(ff: FreeFem) -> Check:
    """Load every plugin the templates need and solve a tiny problem with each solver."""
    script = (
        "".join(f'load "{p}"\n' for p in REQUIRED_PLUGINS)
        + "mesh3 Th = cube(2, 2, 2);\nfespace Vh(Th, P1);\nVh u, v;\n"
        + "solve P(u, v, solver=sparsesolver) = int3d(Th)(dx(u)*dx(v) + dy(u)*dy(v) + dz(u)*dz(v))"
        + " - int3d(Th)(v) + on(1, 2, 3, 4, 5, 6, u = 0);\n"
        + 'cout << "cupflow-smoke " << u[].max << endl;\n'
    )
    with tempfile.TemporaryDirectory(prefix="cupflow-doctor-") as tmp:
        (Path(tmp) / "smoke.edp").write_text(script)
        try:
            proc = subprocess.run(
                [ff.binary, "-nw", "-v", "0", "smoke.edp"],
                cwd=tmp,
                env=ff.env(),
                capture_output=True,
                text=True,
                timeout=120,
                check=False,
            )
        except (OSError, subprocess.TimeoutExpired) as err:
            return Check("FreeFEM smoke test", False, str(err), APT_FIX)
    m = re.search(r"cupflow-smoke\s+(\S+)", proc.stdout)
    value = m.group(1) if m else "nothing"
    try:
        ok = proc.returncode == 0 and float(value) > 0
    except ValueError:
        ok = False
    detail = (
        f"plugins {', '.join(REQUIRED_PLUGINS)} load; a Poisson solve gives max u = {value}"
        if ok
        else f"exit {proc.returncode}: {(proc.stdout + proc.stderr).strip()[-400:]}"
    )
    return Check("FreeFEM smoke test", ok, detail, "" if ok else APT_FIX)


def doctor() -> list[Check]:
    """Every check ``cupflow doctor`` prints, in order.  Never raises."""
    checks: list[Check] = []
    ff: FreeFem | None = None
    try:
        binary = freefem_binary()
        checks.append(Check("FreeFEM binary", True, binary))
    except InstallError as err:
        checks.append(Check("FreeFEM binary", False, str(err), APT_FIX))
        binary = None
    if binary:
        try:
            version = freefem_version(binary)
            checks.append(Check("FreeFEM version", True, version))
        except InstallError as err:
            checks.append(Check("FreeFEM version", False, str(err), APT_FIX))
            version = ""
    try:
        pdir = plugin_dir()
        missing = [p for p in REQUIRED_PLUGINS if not (Path(pdir) / f"{p}.so").is_file()]
        if missing:
            checks.append(Check("FreeFEM plugins", False, f"{pdir} lacks {', '.join(missing)}", APT_FIX))
        else:
            checks.append(Check("FreeFEM plugins", True, f"{pdir} ({', '.join(REQUIRED_PLUGINS)})"))
            if binary and version:
                ff = FreeFem(binary, version, pdir)
    except InstallError as err:
        checks.append(Check("FreeFEM plugins", False, str(err), APT_FIX))
    b = blas()
    checks.append(
        Check(
            "BLAS",
            b is not None,
            b or "only the reference BLAS: direct solvers run 3-10x slower",
            "" if b else "apt-get install -y libopenblas0-pthread",
        )
    )
    gv = gmsh_version()
    checks.append(Check("gmsh", gv != "not installed", gv, "" if gv != "not installed" else "pip install gmsh"))
    for mod, fix in (
        ("meshio", "pip install meshio"),
        ("jinja2", "pip install jinja2"),
        ("mmgpy", "pip install mmgpy  (mmg3d: the anisotropic edge refinement)"),
    ):
        try:
            m = __import__(mod)
            checks.append(Check(mod, True, str(getattr(m, "__version__", "installed"))))
        except ImportError:
            checks.append(Check(mod, False, "not installed", fix))
    checks.append(_own_plugin())
    if ff is not None:
        checks.append(_smoke_test(ff))
    return checks


def _own_plugin() -> Check:
    """cupflow's plugins (solvers ``mumps-keep``, ``mumps-ooc``; the compiled Yeoh assembly):
    built now if they are not yet."""
    name = f"cupflow's plugins ({', '.join(plugin.NAMES)})"
    try:
        folder = plugin.ensure()
    except InstallError as err:
        return Check(name, False, str(err), plugin.APT_FIX)
    return Check(name, True, str(folder))
