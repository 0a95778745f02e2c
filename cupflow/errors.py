"""One error hierarchy for cupflow.

Library code raises these; the CLI turns any :class:`CupflowError` into a
one-paragraph message and a non-zero exit code.  Foreign errors are wrapped
with ``raise ... from err`` so the cause is kept.
"""

from __future__ import annotations


class CupflowError(Exception):
    """Base class of every error cupflow raises on purpose."""


class DesignError(CupflowError, ValueError):
    """A design parameter is out of range or breaks a fabrication limit."""


class SpecError(CupflowError, ValueError):
    """A sweep specification (TOML) is malformed."""


class MeshError(CupflowError, RuntimeError):
    """gmsh could not build or mesh the geometry."""


class RenderError(CupflowError, ValueError):
    """A value could not be rendered safely into a FreeFEM script."""


class InstallError(CupflowError, RuntimeError):
    """A tool a solve needs (FreeFEM, its plugins) is missing or broken."""


class SolveError(CupflowError, RuntimeError):
    """FreeFEM failed, or its output could not be trusted."""


class StoreError(CupflowError, RuntimeError):
    """A results file is missing, foreign or of an unsupported schema version."""
