"""What every command shares: the parser that fails in one line, common options, progress,
reading a packing file, and the one-line form of jaxgran's own errors."""

from __future__ import annotations

import argparse

from ..errors import JaxgranError
from ..io import load_any
from ..progress import terminal_progress


class Parser(argparse.ArgumentParser):
    """A bad option is one line too (and exit status 2), like every other jaxgran error."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def add_figure_options(p: argparse.ArgumentParser) -> None:
    """``--format``, ``--dpi`` and ``--units`` for a command that writes figures."""
    from ..plot import FIGURE_FORMATS  # matplotlib: imported once MPLBACKEND is set

    g = p.add_argument_group("figures")
    g.add_argument("--format", default="png", choices=FIGURE_FORMATS, help="figure format")
    g.add_argument("--dpi", type=int, default=150, help="figure resolution (default 150)")
    g.add_argument(
        "--units",
        default="in,lb,lb-in",
        help="unit names for the axis labels: LENGTH,FORCE[,MOMENT] (default in,lb,lb-in)",
    )


def add_quiet_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quiet", action="store_true", help="no progress (shown only on a terminal)")


def seed_type(text: str) -> int:
    """argparse type of a ``--seed``: an integer >= 0."""
    try:
        v = int(text)
    except ValueError:
        v = -1
    if v < 0:
        raise argparse.ArgumentTypeError(f"a seed is an integer >= 0, got {text!r}")
    return v


def progress(args: argparse.Namespace) -> bool:
    """progress= for the library: a bar on a terminal, nothing on a pipe or with --quiet."""
    return terminal_progress(getattr(args, "quiet", False))


def load_packing(path):
    """A packing file of any format jaxgran reads (:func:`jaxgran.io.load_any`)."""
    return load_any(path)


def error_line(command: str, exc: JaxgranError) -> str:
    """``jaxgran COMMAND: error: ...``; the library's advice names its argument, on the
    command line it is the flag."""
    msg = str(exc).replace("pass overwrite=True", "pass --overwrite")
    return f"jaxgran {command}: error: {msg}"
