"""Progress on long work: the progress= interface of the library (silent by default,
events to a callable, a tqdm bar for True) and the CLI's choice (a bar on a terminal,
nothing on a pipe or with --quiet), run through a pseudo-terminal."""

from __future__ import annotations

import io
import os
import pty
import select
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import jaxgran
from jaxgran.packings import hexagonal_disks
from jaxgran.progress import LinePrinter, ProgressEvent, Reporter, reporter, terminal_progress

ROOT = Path(__file__).resolve().parents[1]


def test_reporter_events_and_bar():
    seen: list[ProgressEvent] = []
    with reporter(seen.append, "task", 3) as rep:
        rep.phase("start")
        rep.advance(2, "two")
        rep.advance(1)
    assert [(e.message, e.done, e.total, e.finished) for e in seen] == [
        ("start", 0, 3, False),
        ("two", 2, 3, False),
        ("two", 3, 3, False),
        ("done", 3, 3, True),
    ]
    assert all(e.task == "task" and e.elapsed >= 0 for e in seen)
    silent = reporter(None, "task")
    assert not silent.enabled
    silent.phase("x")  # no error, no output
    buf = io.StringIO()
    with Reporter(True, "solve", 4, unit="point", stream=buf) as rep:
        rep.advance(4, "all")
    text = buf.getvalue()
    assert "solve" in text and "4/4" in text and "100%" in text and "done" in text
    with pytest.raises(TypeError, match="progress must be"):
        reporter("yes", "task")


def test_line_printer_writes_one_line_a_step(capsys):
    buf = io.StringIO()
    with reporter(LinePrinter(stream=buf), "reproduce", 7) as rep:
        rep.advance(1, "packing")
        rep.advance(2, "case I")
    lines = buf.getvalue().splitlines()  # two steps, the finished event not written
    assert [ln[:5] + ln[12:] for ln in lines] == ["[1/7] s  packing", "[3/7] s  case I"]
    assert all(float(ln[5:12]) >= 0 and ln[5:9] == "    " for ln in lines)
    log = LinePrinter("{task} [{message}] {done:>4d}/{total} {elapsed:7.2f} s  {detail}")
    log(ProgressEvent("calibrate", "lm", 3, 100, 0.5, detail="loss 1e-03"))
    log(ProgressEvent("calibrate", "lm", 3, 100, 0.5, finished=True))
    assert capsys.readouterr() == ("", "calibrate [lm]    3/100    0.50 s  loss 1e-03\n")
    every = LinePrinter("{message}", buf, finished=True)
    every(ProgressEvent("t", "end", 1, 1, 0.0, finished=True))
    assert buf.getvalue().endswith("\nend\n")


def test_terminal_progress_on_a_pty_a_pipe_and_quiet():
    master, slave = pty.openpty()
    r, w = os.pipe()
    try:
        with open(slave, "w", closefd=False) as tty, open(w, "w", closefd=False) as pipe:
            assert terminal_progress(False, tty) is True
            assert terminal_progress(True, tty) is False
            assert terminal_progress(False, pipe) is False
        assert terminal_progress(False, io.StringIO()) is False
    finally:
        for fd in (master, slave, r, w):
            os.close(fd)


def test_solve_discrete_reports_its_phases():
    p = hexagonal_disks(4, 4)
    law = jaxgran.LinearContactLaw(kn=1.0, ks=0.5, G=0.1)
    f = np.zeros((p.num_particles, 2))
    pos = np.asarray(p.positions)
    a, b = int(np.argmin(pos[:, 0])), int(np.argmax(pos[:, 0]))
    d = (pos[b] - pos[a]) / np.linalg.norm(pos[b] - pos[a])
    f[a], f[b] = -d, d
    seen = []
    sol = jaxgran.solve_discrete(p, law, forces=f, solver="direct", progress=seen.append)
    msgs = [e.message for e in seen]
    assert msgs[0] == "checks" and msgs[-1] == "done" and seen[-1].finished
    assert {"blocks", "factor / solve", "solve", "post"} <= set(msgs)
    assert seen[0].task == f"solve_discrete ({p.num_particles} particles)"
    # the phases reported are the ones timed in the solver's statistics
    assert [k for k, _ in sol.stats.phases][:2] == ["checks", "blocks"]


def test_sweep_and_homogenize_report_progress():
    from jaxgran.homogenize import effective_stiffness
    from jaxgran.periodic import hexagonal_lattice
    from jaxgran.sweep import law_grid, sweep_moduli

    p = hexagonal_disks(3, 3)
    seen = []
    grid = law_grid(d=2, kn=[1.0], ks_over_kn=[0.2, 0.4, 0.6], G=[0.0])
    mod = sweep_moduli(p, grid, chunk_size=2, progress=seen.append)
    assert len(mod["bulk"]) == 3
    assert [e.done for e in seen] == [0, 2, 3, 3] and seen[-1].finished
    assert seen[0].total == 3 and seen[1].message == "2/3 points"
    seen.clear()
    law = jaxgran.LinearContactLaw(kn=1.0, ks=0.5, G=0.1)
    ex = effective_stiffness(hexagonal_lattice(3, 3), law, progress=seen.append)
    msgs = [e.message for e in seen]
    assert msgs[0].startswith("assembly") and "reduce" in msgs and msgs[-1] == "done"
    assert any(m.startswith("factor and solve") for m in msgs)
    assert np.isfinite(ex.C).all()


SWEEP = ["sweep", "--particles", "16", "--radius", "0.5", "--coordination", "4.2"]
SWEEP += ["--ks-over-kn", "0.2,1", "--G", "0", "--chunk", "1", "--no-plot", "--overwrite"]


def _run_on_pty(argv, cwd):
    """Run the CLI with stdout and stderr on a pseudo-terminal; return what it wrote."""
    master, slave = pty.openpty()
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env["COLUMNS"] = "100"
    proc = subprocess.Popen(
        [sys.executable, "-m", "jaxgran.cli", *argv],
        stdin=subprocess.DEVNULL,
        stdout=slave,
        stderr=slave,
        cwd=cwd,
        env=env,
    )
    os.close(slave)
    chunks = []
    try:
        while True:
            ready, _, _ = select.select([master], [], [], 240)
            if not ready:
                proc.kill()
                raise AssertionError("the CLI wrote nothing for 240 s")
            try:
                data = os.read(master, 4096)
            except OSError:  # EIO: the child closed the terminal
                break
            if not data:
                break
            chunks.append(data)
    finally:
        os.close(master)
        rc = proc.wait(timeout=240)
    return rc, b"".join(chunks).decode("utf-8", "replace")


def test_cli_progress_on_a_terminal_not_on_a_pipe(tmp_path, capsys):
    from jaxgran.cli import main

    rc, out = _run_on_pty([*SWEEP, "--out", str(tmp_path / "tty")], tmp_path)
    assert rc == 0, out[-3000:]
    assert "sweep: 100%" in out and "2/2" in out and "point" in out
    # the same command with stderr on a pipe (in this process): no bar
    r, w = os.pipe()
    old = sys.stderr
    try:
        with open(w, "w", closefd=True) as pipe:
            sys.stderr = pipe
            assert main([*SWEEP, "--out", str(tmp_path / "pipe")]) == 0
    finally:
        sys.stderr = old
    with open(r, "rb") as f:
        err = f.read().decode()
    assert "%|" not in err and "point/s" not in err and "sweep: 2 points" in err
    capsys.readouterr()
