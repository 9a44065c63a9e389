"""Every ```python block of README.md runs as a reader would paste it: in order, in one
namespace, in a fresh interpreter (JAX's default configuration, not the test suite's x64),
without an error and without a single warning."""

import json
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
BLOCK = re.compile(r"^```python[ \t]*\n(.*?)^```[ \t]*$", re.S | re.M)

DRIVER = textwrap.dedent(
    """
    import json, sys, traceback, warnings
    blocks = json.load(sys.stdin)
    ns, report = {"__name__": "__readme__"}, []
    for i, code in enumerate(blocks):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                exec(compile(code, f"README.md python block {i + 1}", "exec"), ns)
                error = None
            except BaseException:
                error = traceback.format_exc()
        report.append({"warnings": [f"{w.category.__name__}: {w.message}" for w in caught],
                       "error": error})
        if error:
            break
    checks = {}
    if "forces" in ns and "packing" in ns:  # the first look's loads
        import numpy as np
        f = np.asarray(ns["forces"])
        x = np.asarray(ns["packing"].positions) - np.asarray(ns["packing"].origin)
        checks = {"net_force": float(np.abs(f.sum(0)).max()),
                  "net_moment": float(abs(np.sum(x[:, 0] * f[:, 1] - x[:, 1] * f[:, 0])))}
    print("README-REPORT " + json.dumps({"blocks": report, "checks": checks}))
    """
)


def python_blocks(text: str) -> list[str]:
    return BLOCK.findall(text)


def test_the_block_pattern_finds_blocks():
    text = "a\n```python\nx = 1\n```\n```bash\nls\n```\n```python\ny = x + 1\n```\n"
    assert python_blocks(text) == ["x = 1\n", "y = x + 1\n"]


def test_readme_python_blocks_run_without_warnings(tmp_path):
    blocks = python_blocks(README.read_text(encoding="utf-8"))
    assert blocks, "README.md has no ```python block"
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("JAX_ENABLE_X64", None)
    proc = subprocess.run(
        [sys.executable, "-c", DRIVER],
        input=json.dumps(blocks),
        capture_output=True,
        text=True,
        cwd=tmp_path,  # whatever a block writes lands here
        env=env,
        timeout=600,
    )
    line = next((ln for ln in proc.stdout.splitlines() if ln.startswith("README-REPORT ")), None)
    assert line is not None, proc.stdout[-2000:] + proc.stderr[-4000:]
    rep = json.loads(line.split(" ", 1)[1])
    assert len(rep["blocks"]) == len(blocks)
    for i, b in enumerate(rep["blocks"]):
        assert b["error"] is None, f"README.md python block {i + 1} fails:\n{b['error']}"
        assert not b["warnings"], f"README.md python block {i + 1} warns: {b['warnings']}"
    if rep["checks"]:  # balanced loads: no net force, no net moment about the origin
        assert rep["checks"]["net_force"] < 1e-12
        assert rep["checks"]["net_moment"] < 1e-12
