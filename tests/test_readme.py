"""Every ```python block of README.md runs, in order in one namespace (as a reader would
paste them), without an error and without a single warning."""

import re
import warnings
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"
BLOCK = re.compile(r"^```python[ \t]*\n(.*?)^```[ \t]*$", re.S | re.M)


def python_blocks(text: str) -> list[str]:
    return BLOCK.findall(text)


def test_the_block_pattern_finds_blocks():
    text = "a\n```python\nx = 1\n```\n```bash\nls\n```\n```python\ny = x + 1\n```\n"
    assert python_blocks(text) == ["x = 1\n", "y = x + 1\n"]


def test_readme_python_blocks_run_without_warnings():
    blocks = python_blocks(README.read_text(encoding="utf-8"))
    assert blocks, "README.md has no ```python block"
    ns: dict = {"__name__": "__readme__"}
    for i, code in enumerate(blocks):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            exec(compile(code, f"README.md python block {i + 1}", "exec"), ns)
        shown = [f"{w.category.__name__}: {w.message}" for w in caught]
        assert not shown, f"README.md python block {i + 1} warns: {shown}"
    # the first look's loads are balanced: no net force, no net moment about the origin
    if "forces" in ns and "packing" in ns:
        import numpy as np

        f = np.asarray(ns["forces"])
        x = np.asarray(ns["packing"].positions) - np.asarray(ns["packing"].origin)
        assert np.abs(f.sum(0)).max() < 1e-12
        assert abs(np.sum(x[:, 0] * f[:, 1] - x[:, 1] * f[:, 0])) < 1e-12
