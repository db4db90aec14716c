"""The README's Python quick start runs and prints what the README says."""

import contextlib
import io
import re
from pathlib import Path

import numpy as np

from diffik.seed import reference as seed

README = Path(__file__).resolve().parent.parent / "README.md"


def test_quick_start_reaches_the_seed_fixed_point() -> None:
    text = README.read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks, "the README has no python block"
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(blocks[0], "README.md", "exec"), {})
    first = out.getvalue().splitlines()[0]
    q = np.array([float(x) for x in first.strip("[] ").split()])
    # The minimum-norm joints reaching (3, 3) (the seed's exact fixed point); the
    # README prints them to 8 digits.
    np.testing.assert_allclose(q, seed.FIXED_POINT, atol=1e-6)
    commented = re.search(r"print\(configuration\.q\)\s+# \[([^\]]+)\]", blocks[0])
    assert commented is not None
    np.testing.assert_allclose([float(x) for x in commented.group(1).split()], q, atol=1e-8)


def test_loop_example_tracks_the_circle() -> None:
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert len(blocks) >= 2, "the README's loop example is missing"
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(blocks[1], "README.md", "exec"), {})
    error = float(out.getvalue().split()[0])
    # The README prints the error to its last digit (0.0007 m): the run rounds to it.
    printed = re.search(r"print\(log\.tip_error\[-1000:\]\.max\(\)\).*: ([0-9.]+)\n", blocks[1])
    assert printed is not None, "the README's loop example no longer prints its error"
    digits = len(printed.group(1).split(".")[1])
    assert round(error, digits) == float(printed.group(1)), (error, printed.group(1))
