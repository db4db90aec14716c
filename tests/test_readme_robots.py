"""The README's real-robot block runs and prints what its comment says (G1, Menagerie)."""

import contextlib
import io
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

README = Path(__file__).resolve().parent.parent / "README.md"


def test_the_g1_block_reaches_the_hand_target_with_the_feet_held(
    menagerie_model: Callable[..., Any],
) -> None:
    menagerie_model("unitree_g1")  # skips, saying why, without the Menagerie models
    text = README.read_text().split("## Real robots", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) == 1, "the README's real-robot section has one python block"
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(blocks[0], "README.md", "exec"), {})
    printed = re.fullmatch(r"hand error (\S+) m, worst drift (\S+) m\n", out.getvalue())
    assert printed is not None, out.getvalue()
    hand, drift = (float(x) for x in printed.groups())
    comment = re.search(r"# (\S+) m, (\S+) m\n", blocks[0])
    assert comment is not None
    # The printed values, to the one digit the README shows.
    assert f"{hand:.0e}" == comment.group(1) and f"{drift:.0e}" == comment.group(2)
    assert hand < 1e-4  # the hand is at its target (10 cm away at the start)
    assert drift < 2e-3  # feet and CoM held (level 1) within 2 mm while it moves
