"""`docs/discrete.md` runs as written: its `python` blocks, in order, in one namespace, and their outcomes hold."""

from __future__ import annotations

from pathlib import Path

import pytest
from test_own_domain import python_blocks

PAGE = Path(__file__).resolve().parents[1] / "docs" / "discrete.md"


@pytest.fixture(scope="module")
def page():
    namespace = {"__name__": "discrete_doc"}
    for number, code in enumerate(python_blocks(PAGE.read_text(encoding="utf-8")), 1):
        exec(compile(code, f"{PAGE.name}, python block {number}", "exec"), namespace)
    return namespace


def test_the_blocks_are_found():
    assert len(python_blocks(PAGE.read_text(encoding="utf-8"))) == 4


@pytest.mark.slow  # about 15 s on 2 cores
def test_the_page_runs_and_its_outcomes_hold(page):
    herd, mt, st = page["herd"], page["mt"], page["st"]
    assert page["ari"] == 1.0 and mt.family_.name == "categorical" and mt.start_rows_ == "all"
    held_out = page["held_out"]
    assert page["true_ll"] > mt.score(held_out) > st.score(held_out) + 2
    # the learned tables are close to the true 0.8 of the neighbour's heading (right) and of its opposite (left)
    base, context = mt.n_components + 1, page["context"]
    follower, contrarian = page["follower"], page["contrarian"]
    assert mt.parameters_[2].theta[follower * base + contrarian, context][2] > 0.6
    assert mt.parameters_[2].theta[contrarian * base + contrarian, context][0] > 0.6
    assert herd.object_types.size == 21
    results = page["results"]
    assert results["lookahead with MT"]["value"] > results["random"]["value"] + 0.5
    assert results["lookahead with MT"]["success_rate"] > 0.5 and results["random"]["success_rate"] == 0.0
