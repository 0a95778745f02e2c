"""Supervising one FreeFEM process: its work folder, timeout, kill, peak memory and log.

Every fidelity runs FreeFEM through :func:`run_freefem` in a :class:`Workdir`;
a SolveError quotes :func:`log_tail`.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cupflow.errors import SolveError
from cupflow.freefem import render, tools

#: Seconds a FreeFEM run may take when no timeout is given.
DEFAULT_TIMEOUT_S = 3600.0


#: Seconds between looks at a running FreeFEM's memory: the first pause, then 1.5 times
#: the last, up to the most.  Each look (reading ``/proc/<pid>/status``) is CPU taken from
#: a worker solving beside this one; a screening design's FreeFEM runs 0.8 s.
POLL_FIRST_S = 0.002
POLL_MAX_S = 0.02

#: Lines of the log quoted in a SolveError.
LOG_TAIL_LINES = 15


SCRIPT_FILE = "script.edp"


LOG_FILE = "freefem.log"


@dataclass
class Run:
    """One FreeFEM run: exit code, wall time, peak memory, its files."""

    returncode: int
    seconds: float
    peak_memory_MB: float | None
    log_path: Path
    timed_out: bool = False


#: Linux's prctl option that sends a signal to a child when its parent dies.
_PR_SET_PDEATHSIG = 1


_LIBC = ctypes.CDLL(None, use_errno=True) if sys.platform.startswith("linux") else None


def _die_with_parent(parent: int) -> None:
    """In the child before ``exec``: SIGKILL when the parent dies (Linux), so FreeFEM never
    outlives a killed worker; it exits at once if the parent is already gone."""
    if _LIBC is not None:
        _LIBC.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != parent:
        os._exit(1)


def _kill(proc: subprocess.Popen[bytes]) -> tuple[int, int, Any]:
    """Kill the child's process group (its session) and reap it: ``os.wait4``'s answer."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    return os.wait4(proc.pid, 0)


def run_freefem(
    workdir: str | os.PathLike[str],
    script: str = SCRIPT_FILE,
    timeout: float | None = None,
    ff: tools.FreeFem | None = None,
) -> Run:
    """``FreeFem++ -nw -v 0 script`` in ``workdir`` (its cwd), output to ``freefem.log``.

    The child's own peak resident memory is its ``VmHWM`` (``/proc/<pid>/status``),
    read while it runs: ``ru_maxrss`` from ``os.wait4`` also counts the memory
    the child had before ``exec``, a copy of this (Python) process, which hid
    the peak of every solve smaller than its parent.  ``ru_maxrss`` is the
    fallback where ``/proc`` is missing.  On timeout the child's process group
    is killed; so it is when this call is interrupted (Ctrl-C, which the child,
    in its own session, does not see; or any other exception), and the child
    dies with this process if it is killed (Linux: ``PR_SET_PDEATHSIG``).
    """
    ff = ff or tools.freefem()
    wd = Path(workdir)
    log_path = wd / LOG_FILE
    limit = DEFAULT_TIMEOUT_S if timeout is None else float(timeout)
    t0 = time.perf_counter()
    with log_path.open("wb") as log:
        try:
            proc = subprocess.Popen(
                [ff.binary, "-nw", "-v", "0", render.fname(script, quote=False)],
                cwd=wd,
                env=ff.env(),
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                preexec_fn=functools.partial(_die_with_parent, os.getpid()),
            )
        except OSError as err:
            raise SolveError(f"could not start {ff.binary}: {err}") from err
        timed_out = False
        hwm_kb = 0
        pause = POLL_FIRST_S
        name = Path(ff.binary).name[:15].encode()  # the kernel's comm field: 15 characters
        try:
            while True:
                hwm_kb = max(hwm_kb, _vm_hwm_kb(proc.pid, name))
                pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
                if pid == proc.pid:
                    break
                if time.perf_counter() - t0 > limit:
                    timed_out = True
                    pid, status, usage = _kill(proc)
                    break
                # often at first, a short script (a tiny one ends within 0.1 s) must be seen running;
                # then seldom: each look costs the CPU a worker beside this one solves on
                time.sleep(pause)
                pause = min(1.5 * pause, POLL_MAX_S)
        except BaseException:
            with contextlib.suppress(ChildProcessError):  # already reaped
                _kill(proc)
            raise
    code = os.waitstatus_to_exitcode(status)
    proc.returncode = code  # reaped here: keep Popen from waiting again
    peak_kb = hwm_kb or usage.ru_maxrss
    return Run(
        returncode=code,
        seconds=time.perf_counter() - t0,
        peak_memory_MB=peak_kb / 1024.0 if peak_kb else None,
        log_path=log_path,
        timed_out=timed_out,
    )


def _vm_hwm_kb(pid: int, name: bytes) -> int:
    """A running process's peak resident memory (kB) once it runs ``name``; 0 when unknown
    (not yet exec'd, gone, or no ``/proc``)."""
    try:
        with open(f"/proc/{pid}/status", "rb") as f:
            text = f.read()
    except OSError:
        return 0
    # "Name:\tFreeFem++\n" is the first line; VmHWM's value is in kB
    if not text.startswith(b"Name:\t" + name + b"\n"):
        return 0
    at = text.find(b"\nVmHWM:")
    if at < 0:
        return 0
    return int(text[at + 7 : text.index(b"\n", at + 1)].split()[0])


def log_tail(path: str | os.PathLike[str], lines: int = LOG_TAIL_LINES) -> str:
    try:
        text = Path(path).read_text(errors="replace")
    except OSError:
        return "(no log)"
    return "\n".join(text.rstrip().splitlines()[-lines:])


class Workdir:
    """A given folder, or a temporary one removed on exit (after a SolveError its log stays)."""

    def __init__(self, workdir: str | os.PathLike[str] | None) -> None:
        self.given = workdir
        self.path: Path | None = None

    def __enter__(self) -> Path:
        if self.given is None:
            self.path = Path(tempfile.mkdtemp(prefix="cupflow-"))
        else:
            self.path = Path(self.given)
            self.path.mkdir(parents=True, exist_ok=True)
        return self.path

    def __exit__(self, exc_type: type[BaseException] | None, *exc: object) -> None:
        if self.given is not None or self.path is None:
            return
        if exc_type is not None and issubclass(exc_type, SolveError):
            # the error names the log: keep it, the scripts and the results files, drop the
            # bulky rest; a run in a subfolder (the rim fallback's) keeps the same
            for f in self.path.rglob("*"):
                if f.is_file() and f.suffix != ".edp" and f.name not in (LOG_FILE, render.RESULT_FILE):
                    f.unlink(missing_ok=True)
            return
        shutil.rmtree(self.path, ignore_errors=True)
