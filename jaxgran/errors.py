"""One exception family for jaxgran, so callers can catch precisely.

Every error says what is wrong and where: which particle, which contact, which line of
which file. Errors are raised from plain-numpy validation before any JAX tracing, so a
user never sees a traceback from deep inside JAX for bad input.
"""

from __future__ import annotations

from collections.abc import Iterable


def fmt_ids(ids: Iterable, limit: int = 20) -> str:
    """Indices (particles, contacts, dofs; numpy or Python ints) as a plain list for a
    message, e.g. ``[3, 16]`` (never ``[np.int64(16)]``); past ``limit`` entries
    ``[0, 1, ... (57 in all)]``."""
    vals = [int(i) for i in ids]
    shown = ", ".join(str(i) for i in vals[:limit])
    if len(vals) > limit:
        shown += f", ... ({len(vals)} in all)"
    return f"[{shown}]"


class JaxgranError(Exception):
    """Base class of every error jaxgran raises on purpose."""


class PackingError(JaxgranError, ValueError):
    """A packing is malformed: bad shapes, NaN, non-positive radii, bad contacts, ...

    ``particles`` and ``contacts`` list the offending indices (possibly empty).
    """

    def __init__(self, message: str, *, particles=(), contacts=()):
        super().__init__(message)
        self.particles = tuple(int(i) for i in particles)
        self.contacts = tuple(int(i) for i in contacts)


class ContactLawError(JaxgranError, ValueError):
    """Spring constants of the wrong shape, NaN, or negative where they must not be."""


class LoadError(JaxgranError, ValueError):
    """Loads or prescribed motions that do not fit the packing; ``particles`` names the
    offending particles where there are any."""

    def __init__(self, message: str, *, particles=()):
        super().__init__(message)
        self.particles = tuple(int(i) for i in particles)


class SingularSystemError(JaxgranError):
    """The discrete system cannot be solved uniquely.

    Raised for rattlers (particles without contacts), unsupported clusters (a connected
    group of particles with no constrained degree of freedom) and mechanisms (zero-stiffness
    degrees of freedom). ``particles`` names the particles involved, ``kind`` says which.
    """

    def __init__(self, message: str, *, particles=(), kind: str = "singular"):
        super().__init__(message)
        self.particles = tuple(int(i) for i in particles)
        self.kind = kind


class ConvergenceError(JaxgranError):
    """An iterative solve did not reach its tolerance (see the attached statistics);
    ``particles`` names those with the largest residuals where the solver knows them."""

    def __init__(
        self,
        message: str,
        *,
        iterations: int = -1,
        residual: float = float("nan"),
        particles=(),
    ):
        super().__init__(message)
        self.iterations = iterations
        self.residual = residual
        self.particles = tuple(int(i) for i in particles)


class ParseError(JaxgranError, ValueError):
    """A file could not be read: names the file and, where it applies, the line."""

    def __init__(self, message: str, *, path=None, line: int | None = None):
        where = ""
        if path is not None:
            where = f"{path}"
            if line is not None:
                where += f", line {line}"
            where += ": "
        super().__init__(where + message)
        self.path = None if path is None else str(path)
        self.line = line


class OutputExistsError(JaxgranError, FileExistsError):
    """Refusing to overwrite an existing file or folder without an explicit flag."""


class WriteError(JaxgranError, OSError):
    """An output cannot be written: a missing or read-only folder, a path under a file, a
    full disk. The message names the path and the reason; nothing partial is left."""


class FormatError(JaxgranError, ValueError):
    """An unsupported file format or a bad argument to a reader or writer."""


class MissingDependencyError(JaxgranError, ImportError):
    """An optional dependency needed for this feature is not installed (the message names
    the extra to install, e.g. ``pip install jaxgran[vtk]``)."""


class FitError(JaxgranError, ValueError):
    """The particle motions cannot be fitted: wrong shapes, NaN, too few particles, or
    particles whose positions do not determine the monomials (e.g. all on a line)."""


class OptionError(JaxgranError, ValueError):
    """An option of a function has a value it does not accept (the message lists those it does)."""


class TransformError(JaxgranError, TypeError):
    """A jaxgran function met a JAX transformation it cannot honour: a function that is not
    transformable got a tracer (the message names the transformable one), or a transformable
    one was traced with ``jax_enable_x64`` off, where float64 is impossible (the message says
    how to enable it). See README, "JAX transformations"."""
