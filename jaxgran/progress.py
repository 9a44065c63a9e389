"""Progress of long work: one small interface for the library, tqdm on a terminal.

Every jaxgran function that can run long (``solve_discrete``, the sweeps, ``calibrate``,
``effective_stiffness`` / ``homogenize_report``, ``write_vtk_series``) takes ``progress=``:

* ``None`` or ``False`` (the default): silent;
* ``True``: a tqdm bar (steps with a known count) or phase line on ``sys.stderr``;
  a task reported as numbered step lines (``jaxgran.reproduce``, calibration's log) prints
  them with :class:`LinePrinter` instead;
* a callable: called with a :class:`ProgressEvent` at every step and phase.

The terminal output of the library is written here and only here (the tqdm bar of
:class:`Reporter` and :class:`LinePrinter`, the one line reporter); no other library module
prints. The library never decides by itself whether output goes to a terminal: the command
line does (:func:`terminal_progress`: a bar on a terminal, nothing on a pipe or with
``--quiet``).

Example::

    events = []
    sol = jaxgran.solve_discrete(packing, law, forces=f, progress=events.append)
    [e.message for e in events]  # ['checks', 'assembly', 'factor', ...]
"""

from __future__ import annotations

import dataclasses
import io
import os
import sys
import time
from collections.abc import Callable
from typing import IO

__all__ = ["LinePrinter", "ProgressEvent", "Reporter", "reporter", "terminal_progress"]


@dataclasses.dataclass(frozen=True)
class ProgressEvent:
    """One step or phase of a long task.

    Fields: ``task`` (e.g. ``"solve_discrete"``), ``message`` (the phase or step, e.g.
    ``"factor"``), ``done`` and ``total`` (steps done and expected; ``total`` None when
    unknown), ``elapsed`` (seconds since the task began), ``finished`` (the last event),
    ``detail`` (more about the step, e.g. calibration's loss and parameters; may be empty)."""

    task: str
    message: str
    done: int
    total: int | None
    elapsed: float
    finished: bool = False
    detail: str = ""


ProgressArg = bool | None | Callable[[ProgressEvent], object]


class Reporter:
    """Reports one task's steps to a ``progress=`` argument (see the module docstring).

    ``phase(message)`` names what runs now (no step counted), ``advance(n, message)`` counts
    ``n`` steps done, ``close()`` ends the task (also on leaving a ``with`` block)."""

    def __init__(
        self,
        progress: ProgressArg,
        task: str,
        total: int | None = None,
        *,
        unit: str = "step",
        stream: IO[str] | None = None,
    ):
        self.task, self.total, self.done = task, total, 0
        self.t0 = time.perf_counter()
        self._cb = progress if callable(progress) else None
        self._bar = None
        self._closed = False
        self.message = ""
        if progress is True:
            from tqdm.auto import tqdm

            stream = stream if stream is not None else sys.stderr
            sized = _has_width(stream)  # a terminal that reports 0 columns: fixed width
            self._bar = tqdm(
                total=total,
                desc=task,
                unit=unit,
                file=stream,
                leave=True,
                dynamic_ncols=sized,
                ncols=None if sized else 100,
                nrows=None if sized else 24,
                mininterval=0.2,
                bar_format=None
                if total
                else "{desc}{postfix} [{elapsed}]",  # phase line when no count is known
            )
        elif progress not in (None, False) and self._cb is None:
            raise TypeError(
                f"progress must be None, a bool or a callable, got {type(progress).__name__}"
            )

    @property
    def enabled(self) -> bool:
        return self._cb is not None or self._bar is not None

    def _emit(self, finished: bool = False) -> None:
        if self._cb is not None:
            self._cb(
                ProgressEvent(
                    self.task,
                    self.message,
                    self.done,
                    self.total,
                    time.perf_counter() - self.t0,
                    finished,
                )
            )

    def phase(self, message: str) -> None:
        """Name the phase that runs now."""
        self.message = message
        if self._bar is not None:
            self._bar.set_postfix_str(message, refresh=True)
        self._emit()

    def advance(self, n: int = 1, message: str | None = None) -> None:
        """Count ``n`` more steps done (optionally naming the next)."""
        self.done += n
        if message is not None:
            self.message = message
        if self._bar is not None:
            if message is not None:
                self._bar.set_postfix_str(message, refresh=False)
            self._bar.update(n)
        self._emit()

    def close(self, message: str = "done") -> None:
        if self._closed:
            return
        self._closed = True
        self.message = message
        if self._bar is not None:
            self._bar.set_postfix_str(message, refresh=False)
            self._bar.close()
        self._emit(finished=True)

    def __enter__(self) -> Reporter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close("done" if exc_type is None else f"failed ({exc_type.__name__})")


class LinePrinter:
    """The library's one line reporter: a callable for ``progress=`` that writes one line a
    :class:`ProgressEvent` to ``stream`` (default: ``sys.stderr`` when the line is written),
    flushed at once.

    ``fmt`` is a :meth:`str.format` template over the event's fields (``task``, ``message``,
    ``done``, ``total``, ``elapsed``, ``detail``); the default gives ``jaxgran reproduce``'s
    step lines, ``[3/7]    1.2 s  case I: ...``. The finished event of a :class:`Reporter`
    (``finished=True``) is written only with ``finished=True``.

    Example::

        log = LinePrinter("{task} [{message}] {done:>4d}/{total}  {detail}")
        log(ProgressEvent("calibrate", "lm", 3, 100, 0.5, detail="loss 1e-3"))
        # calibrate [lm]    3/100  loss 1e-3
    """

    def __init__(
        self,
        fmt: str = "[{done}/{total}] {elapsed:6.1f} s  {message}",
        stream: IO[str] | None = None,
        *,
        finished: bool = False,
    ):
        self.fmt, self.stream, self.finished = fmt, stream, finished

    def __call__(self, event: ProgressEvent) -> None:
        if event.finished and not self.finished:
            return
        stream = self.stream if self.stream is not None else sys.stderr
        stream.write(self.fmt.format(**dataclasses.asdict(event)) + "\n")
        stream.flush()


def _has_width(stream) -> bool:
    try:
        return os.get_terminal_size(stream.fileno()).columns > 0
    except (AttributeError, OSError, ValueError, io.UnsupportedOperation):
        return True  # not a terminal: tqdm's own default


def reporter(
    progress: ProgressArg, task: str, total: int | None = None, *, unit: str = "step"
) -> Reporter:
    """A :class:`Reporter` for ``progress=`` (silent for None/False)."""
    if isinstance(progress, Reporter):  # a caller's reporter: report into it as phases
        outer = progress
        return Reporter(lambda e: outer.phase(f"{task}: {e.message}"), task, total, unit=unit)
    return Reporter(progress, task, total, unit=unit)


def terminal_progress(quiet: bool = False, stream: IO[str] | None = None) -> bool:
    """What the command line passes as ``progress=``: True when ``stream`` (default
    ``sys.stderr``) is a terminal and not ``quiet``; False on a pipe or a file."""
    if quiet:
        return False
    stream = stream if stream is not None else sys.stderr
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False
