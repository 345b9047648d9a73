"""Every CLI command refuses bad options and files at once: one line on stderr naming the option or file, exit 2."""

from __future__ import annotations

import re
import time

import pytest

from mtfactors import collect_uniform
from mtfactors.cli import main
from mtfactors.models import MTFactors, STFactors


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("refusals")
    data = collect_uniform(300, random_state=0)
    data.save(tmp / "data.npz")
    STFactors().fit(data).save(tmp / "st.npz")
    MTFactors(n_components=2, max_iter=2, n_init=1, random_state=0).fit(data).save(tmp / "mt.npz")
    return tmp


CASES = [
    (["collect", "--samples", "0", "--out", "{tmp}/x.npz"], "--samples must be >= 1, got 0"),
    (["collect", "--samples", "1000000000000", "--out", "{tmp}/x.npz"], "n_samples=1000000000000.*of memory"),
    (["collect", "--samples", "10", "--seed", "-1", "--out", "{tmp}/x.npz"], "--seed must be a non-negative int"),
    (["collect", "--samples", "10", "--out", "{tmp}/x.txt"], "--out must end with .npz"),
    (["fit", "{tmp}/data.npz", "--method", "mt", "--gibbs-samples", "0", "--out", "{tmp}/m.npz"],
     "--gibbs-samples must be >= 1"),
    (["fit", "{tmp}/data.npz", "--method", "mt", "--max-iter", "0", "--out", "{tmp}/m.npz"], "--max-iter must be >= 1"),
    (["fit", "{tmp}/data.npz", "--method", "st", "--ridge", "nan", "--out", "{tmp}/m.npz"], "--ridge must be finite"),
    (["fit", "{tmp}/data.npz", "--method", "mt", "--components", "0", "--out", "{tmp}/m.npz"],
     "--components must be >= 1"),
    (["evaluate", "--policy", "mt", "--model", "{tmp}/st.npz"], "--policy mt needs a MT-factors model; .*st.npz"),
    (["evaluate", "--policy", "st", "--model", "{tmp}/mt.npz"], "--policy st needs a ST-factors model; .*mt.npz"),
    (["evaluate", "--policy", "random", "--episodes", "0"], "--episodes must be >= 1"),
    (["evaluate", "--policy", "random", "--episodes", "100000000000"], "--episodes 100000000000 x --max-steps 200"),
    (["evaluate", "--policy", "mt", "--fqi-samples", "1"], "--fqi-samples must be >= 2"),
    (["evaluate", "--policy", "mt", "--fqi-iterations", "0"], "--fqi-iterations must be >= 1"),
    (["evaluate", "--policy", "mt", "--fqi-trees", "0"], "--fqi-trees must be >= 1"),
    (["evaluate", "--policy", "mt", "--fqi-leaf", "5", "0"], "--fqi-leaf must be >= 1"),
    (["evaluate", "--policy", "mt", "--fqi-frozen", "-1"], "--fqi-frozen must be >= 0"),
    (["evaluate", "--policy", "mt", "--depth", "-1"], "--depth must be >= 0"),
    (["evaluate", "--policy", "mt", "--noise-scale", "nan"], "--noise-scale must be finite, got nan"),
    (["evaluate", "--policy", "mt", "--model", "{tmp}/data.npz"], "data.npz: expected a mtfactors.model file"),
    (["reproduce", "--preset", "tiny", "--out", "{tmp}/r", "--workers", "0"], "workers must be >= 1"),
    (["reproduce", "--preset", "tiny", "--out", "{tmp}/data.npz"], "exists and is not a directory"),
]


@pytest.mark.parametrize(("argv", "message"), CASES, ids=[" ".join(a[:3]) + " " + m[:20] for a, m in CASES])
def test_refused_at_once_with_one_line_naming_the_option(files, capsys, argv, message):
    start = time.perf_counter()
    code = main([part.format(tmp=files) for part in argv])
    seconds = time.perf_counter() - start
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert re.search(message, err), err
    assert seconds < 5, f"refused only after {seconds:.1f} s: the check must come before the work"


def test_a_bare_mtfactors_lists_every_command_with_one_line(capsys):
    from mtfactors.cli import COMMANDS

    assert main([]) == 2
    err = capsys.readouterr().err
    assert err.startswith("usage: mtfactors")
    for command in COMMANDS:
        name = command.__name__.rsplit(".", 1)[1].replace("_", "-")
        assert f"\n    {name}" in err, name


def test_every_option_has_help_and_says_its_default():
    # every option but the flags (off unless given) says what it is when left out, None defaults included
    import argparse

    from mtfactors.cli import build_parser

    parser = build_parser()
    commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name, sub in commands.choices.items():
        for action in sub._actions:
            if action.dest == "help":
                continue
            assert action.help, f"{name} {action.option_strings}: no help text"
            flag = isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction))
            if action.option_strings and not action.required and not flag:
                assert "default" in action.help, f"{name} {action.option_strings}: help does not give the default"
