"""`docs/own-domain.md` runs as written: its `python` blocks, in order, in one namespace, and their outcomes hold."""

from __future__ import annotations

import contextlib
import io
import re
import time
from pathlib import Path

import numpy as np
import pytest

TUTORIAL = Path(__file__).resolve().parents[1] / "docs" / "own-domain.md"
BLOCK = re.compile(r"^```python\n(.*?)^```$", re.S | re.M)


def python_blocks(text):
    """The code of every fenced ``python`` block of a markdown text, in order."""
    return BLOCK.findall(text)


def run_tutorial():
    """Execute the tutorial's blocks in one namespace; the namespace, each block's printout and the seconds."""
    namespace = {"__name__": "own_domain_tutorial"}
    printed = []
    start = time.perf_counter()
    for number, code in enumerate(python_blocks(TUTORIAL.read_text(encoding="utf-8")), 1):
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            exec(compile(code, f"{TUTORIAL.name}, python block {number}", "exec"), namespace)
        printed.append(out.getvalue())
    return namespace, printed, time.perf_counter() - start


@pytest.fixture(scope="module")
def tutorial():
    return run_tutorial()


def test_the_blocks_are_found():
    blocks = python_blocks(TUTORIAL.read_text(encoding="utf-8"))
    assert len(blocks) == 7
    assert blocks[0].lstrip().startswith("import numpy as np")


@pytest.mark.slow  # the tutorial: about 15 s on 2 cores
def test_the_tutorial_runs_and_its_outcomes_hold(tutorial):
    namespace, printed, seconds = tutorial
    assert all(printed)  # every block shows something
    beads = namespace["beads"]
    assert namespace["states"].shape == (4, 2, 13, 3) and namespace["same"]
    # MT-factors recovers the two types exactly and is close to the true model; ST-factors is clearly worse
    assert namespace["ari"] == 1.0
    np.testing.assert_array_equal(namespace["mt"].coassignment_,
                                  (beads.object_types[1:, None] == beads.object_types[None, 1:]).astype(float))
    held_out, true_ll = namespace["held_out"], namespace["true_ll"]
    assert abs(namespace["mt"].score(held_out) - true_ll) < 2
    assert namespace["st"].score(held_out) < namespace["mt"].score(held_out) - 3
    # the lookahead with MT-factors beats random by far and reaches the goal in most episodes
    results = namespace["results"]
    lookahead, random = results["lookahead, MT-factors"], results["random"]
    assert lookahead["value"] > random["value"] + 3
    assert lookahead["success_rate"] >= 0.8 > random["success_rate"]
    assert results["lookahead, true model"]["value"] > results["greedy-Q"]["value"]
    assert seconds < 60


NUMBER = re.compile(r"[-+]?\d+(?:\.\d+)?")
SECONDS = re.compile(r"\d+(?:\.\d+)? s\b")


@pytest.mark.slow
def test_the_printed_numbers_are_the_ones_in_the_text(tutorial):
    """Each block's ``text`` block in the tutorial is what it prints: the same words and the same numbers, to
    0.5 (10 for percentages), so that the text stays true; the seconds, which vary, and the alignment are left out."""
    _, printed, _ = tutorial
    text = TUTORIAL.read_text(encoding="utf-8")
    shown = re.findall(r"^```python\n.*?^```\n\n```text\n(.*?)^```$", text, re.S | re.M)
    assert len(shown) == len(printed)
    # Fitted-Q's trees depend on the CPU (the builder's sums are vectorised to the CPU's preferred width), so
    # the text's Q(start) (block 6) and what follows from it (block 7) are its machine's; elsewhere those two
    # blocks are held to the text's words, and their numbers reported as not compared
    q_block = next(i for i, block in enumerate(shown) if block.startswith("Q(start"))
    q_text, q_printed = (block.split(", fitted")[0] for block in (shown[q_block], printed[q_block]))
    same_trees = q_text == q_printed
    for number, (expected, got) in enumerate(zip(shown, printed, strict=True), 1):
        expected, got = SECONDS.sub("? s", expected).strip(), SECONDS.sub("? s", got).strip()
        words = [" ".join(NUMBER.sub("#", value).split()) for value in (expected, got)]
        assert words[1] == words[0], f"block {number} prints\n{got}"
        if number > q_block and not same_trees:
            continue
        for want, have in zip(NUMBER.finditer(expected), NUMBER.finditer(got), strict=True):
            percent = expected[want.end():want.end() + 1] == "%"
            assert abs(float(have.group()) - float(want.group())) <= (10 if percent else 0.5), (
                f"block {number}: {have.group()} where the text says {want.group()}\n{got}")
    if not same_trees:
        pytest.skip(f"the numbers of blocks {q_block + 1}-{len(shown)} were not compared: this CPU's Fitted-Q trees "
                    f"differ from those of the machine the text was printed on ({q_printed!r} against "
                    f"{q_text!r}); their words were, and every block before them")
