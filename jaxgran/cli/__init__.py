"""Command line: ``jaxgran reproduce | info | tensors | homogenize | calibrate | sweep | load``.

One module a command (``add_command(subparsers)`` and ``run(args) -> exit status``);
:mod:`.common` holds what they share. Errors that jaxgran raises on purpose
(:class:`jaxgran.errors.JaxgranError`) are printed as one line naming what is wrong, with
exit status 2; anything else is a bug and shows its traceback.
"""

from __future__ import annotations

import os
import sys

os.environ.setdefault("MPLBACKEND", "Agg")  # before matplotlib: figures without a display

# The library imports JAX but starts no backend, so XLA_FLAGS set in main() still count.
from ..errors import JaxgranError  # noqa: E402
from ..runtime import configure_xla_cpu  # noqa: E402
from . import calibrate, homogenize, info, load, reproduce, sweep, tensors  # noqa: E402
from .common import Parser, error_line  # noqa: E402

__all__ = ["build_parser", "main"]

COMMANDS = (reproduce, info, tensors, homogenize, calibrate, sweep, load)


def build_parser() -> Parser:
    p = Parser(prog="jaxgran", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        command.add_command(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    # jaxgran's own process: avoid XLA's intermittent CPU thread-pool hang (jaxgran.runtime)
    configure_xla_cpu(late="skip")

    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help (0) or a bad option (2, one line printed)
        return 0 if exc.code is None else int(exc.code)
    try:
        return int(args.func(args) or 0)
    except BrokenPipeError:  # e.g. `jaxgran info F | head`: stop quietly (Python's recipe)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except JaxgranError as exc:
        print(error_line(args.command, exc), file=sys.stderr)
        return 2
