"""The Python example of docs/ellipses.md runs as written (its asserts included)."""

from __future__ import annotations

import re
from pathlib import Path

DOC = Path(__file__).resolve().parents[1] / "docs" / "ellipses.md"


def test_the_documented_python_example_runs(capsys):
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(), re.S)
    assert len(blocks) == 1
    exec(compile(blocks[0], str(DOC), "exec"), {})
    printed = capsys.readouterr().out
    # the ring's two edges, the outer one at the drawn centre and size (semi-axes of the filled
    # ellipse's boundary pixels: about half a pixel beyond the drawn 60 x 40)
    assert printed.count("centre (160.00, 120.00)") == 2 and "axes 60.4" in printed and "dark_inside" in printed and "bright_inside" in printed
