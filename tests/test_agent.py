"""The online agent (`mtfactors.online`, `mtfactors learn`): batched episodes that keep every step, the round loop,
same seed same curve, a resumed run (interrupted, killed, a damaged round file) gives an uninterrupted run's curve
without redoing finished rounds, refusals before any work, the lock, the bonus path, the templates."""

from __future__ import annotations

import csv
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from mtfactors import LakeCrossing
from mtfactors._io import load_npz
from mtfactors._rundir import RunLock
from mtfactors.cli import main
from mtfactors.envs import BeadsOnAWire
from mtfactors.models import MTFactors, STFactors
from mtfactors.online import CURVE_COLUMNS, OnlineAgent, learn, load_run, plot_learning_curves, round_seed
from mtfactors.online.store import FORMAT_VERSION
from mtfactors.planning import FittedQ, LookaheadSettings, RandomPolicy, evaluate

ROUND = "mtfactors.online-round"
BEADS = BeadsOnAWire()
#: Tiny settings: about a second per learning round on 2 busy cores.
TINY = dict(rounds=2, episodes_per_round=3, initial_random_episodes=3, eval_episodes=3, max_steps=25,
            q_function=FittedQ(n_samples=2000, n_iterations=8, min_samples_leaf=5),
            lookahead=LookaheadSettings(depth=2, n_rollouts=2), random_state=0)
#: ST-factors with lambda chosen every round by holdout over the paper's grid.
ST = dict(model=STFactors(), model_grid="paper")
MT = dict(model=MTFactors(n_components=2, ridge=1.0, n_init=1, max_iter=5))
TIMING = {"seconds", "fit_seconds", "fqi_seconds", "evaluate_seconds", "gather_seconds"}
CLI_TINY = ["--rounds", "2", "--episodes-per-round", "2", "--initial-episodes", "2", "--eval-episodes", "2",
            "--max-steps", "25", "--fqi-samples", "2000", "--fqi-iterations", "8", "--fqi-leaf", "5", "--depth", "2",
            "--rollouts", "2", "--method", "st", "--quiet"]


def _curve(records):
    """The records without their timing."""
    return [{k: v for k, v in record.items() if k not in TIMING} for record in records]


def _csv(directory):
    """curve.csv without its timing columns."""
    with open(os.path.join(directory, "curve.csv"), newline="") as handle:
        return [{k: v for k, v in row.items() if k not in TIMING} for row in csv.DictReader(handle)]


def _round_files(directory):
    rounds = os.path.join(directory, "rounds")
    return {name: (os.stat(os.path.join(rounds, name)).st_mtime_ns, open(os.path.join(rounds, name), "rb").read())
            for name in sorted(os.listdir(rounds)) if name.endswith(".npz")}


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    """An uninterrupted ST run on the beads, into a directory."""
    out = tmp_path_factory.mktemp("agent") / "clean"
    agent = learn(BEADS, out=out, **ST, **TINY)
    return out, agent


# ------------------------------------------------------------------ episodes
def test_kept_episodes_are_evaluates_episodes_with_every_step_up_to_the_end():
    lake = LakeCrossing()
    result = evaluate(RandomPolicy(lake), n_episodes=6, max_steps=200, random_state=3, domain=lake,
                      keep_transitions=True)
    reference = evaluate(RandomPolicy(lake), n_episodes=6, max_steps=200, random_state=3, domain=lake)
    for key in ("returns", "success", "lengths"):
        np.testing.assert_array_equal(result[key], reference[key])
    data, episode = result["transitions"], result["episode"]
    assert data.n_samples == result["lengths"].sum() and episode.shape == (data.n_samples,)
    assert np.all(np.diff(episode) >= 0)  # episode after episode
    terminal = lake.terminal(data.next_states)
    for e in range(6):
        rows = np.flatnonzero(episode == e)
        np.testing.assert_array_equal(data.states[rows[1:]], data.next_states[rows[:-1]])  # one chain per episode
        assert not terminal[rows[:-1]].any()  # nothing after an episode's end...
        assert terminal[rows[-1]] or rows.size == 200  # ...and its terminal step kept
    assert terminal.sum() >= 1  # random episodes on the lake end at the shore
    np.testing.assert_array_equal(data.states[episode == 0][0], lake.sample_initial(np.random.default_rng(3).spawn(
        6)[0].spawn(3)[0]))
    assert data.domain == lake.to_config() and data.object_types is not None


def test_round_seeds_are_keyed_by_seed_round_and_purpose():
    states = {(s, r, p): tuple(round_seed(s, r, p).generate_state(2)) for s in (0, 1) for r in (0, 1, 2)
              for p in ("gather", "model")}
    assert len(set(states.values())) == len(states)
    assert tuple(round_seed(0, 1, "gather").generate_state(2)) == states[(0, 1, "gather")]


# --------------------------------------------------------------------- loop
def test_the_loop_gathers_round_after_round_and_records_the_curve(clean):
    out, agent = clean
    records = agent.curve_
    assert [r["round"] for r in records] == [0, 1, 2]
    assert records[0]["model"] == "random" and records[0]["steps"] == 0 and records[0]["episodes"] == 0
    assert [r["model"] for r in records[1:]] == ["st", "st"]
    for before, after in zip(records, records[1:], strict=False):
        assert after["steps"] == before["steps_after"] == before["steps"] + before["gathered_steps"]
    assert [r["gathered_episodes"] for r in records] == [3, 3, 3]
    assert agent.transitions_.n_samples == records[-1]["steps_after"]
    assert all(r["ridge"] in (1.0, 0.1, 0.01) and r["selection"] for r in records[1:])  # selected by holdout
    assert agent.rounds_run_ == [0, 1, 2] and agent.rounds_loaded_ == []
    for name in ("config.json", "curve.csv", "curve.png", "report.md"):
        assert (out / name).stat().st_size > 0
    rows = list(csv.DictReader(open(out / "curve.csv")))
    assert tuple(rows[0]) == CURVE_COLUMNS and len(rows) == 3
    assert "| 2 | " in (out / "report.md").read_text()
    run = load_run(out)
    assert _curve(run["records"]) == _curve(records)
    np.testing.assert_array_equal(run["transitions"].next_states, agent.transitions_.next_states)


def test_same_seed_same_curve_another_seed_another_curve(clean):
    _, agent = clean
    again = learn(BEADS, **ST, **TINY)  # in memory this time
    assert _curve(again.curve_) == _curve(agent.curve_)
    np.testing.assert_array_equal(again.transitions_.states, agent.transitions_.states)
    other = learn(BEADS, **ST, **{**TINY, "random_state": 1, "rounds": 1})
    assert [r["gather_value"] for r in other.curve_] != [r["gather_value"] for r in agent.curve_[:2]]


def test_mt_rounds_record_the_types_and_the_evaluation_episodes_are_the_same_every_round(tmp_path):
    agent = learn(BEADS, out=tmp_path / "mt", **{**TINY, "rounds": 1}, **MT)
    record = agent.curve_[1]
    assert record["model"] == "mt" and record["n_components"] == 2 and record["ridge"] == 1.0
    assert len(record["types"]) == BEADS.n_factors - 1 and -1 <= record["types_ari"] <= 1
    assert isinstance(record["converged"], bool)
    _, arrays = load_npz(tmp_path / "mt" / "rounds" / "round-001.npz", ROUND, FORMAT_VERSION)
    assert arrays["assignments"].shape[1] == BEADS.n_factors - 1
    # the evaluation episodes share their initial states and noise across rounds: a random policy's evaluation
    # in round 0 equals evaluate() with the round-0 "evaluate" stream
    reference = evaluate(RandomPolicy(BEADS), n_episodes=3, max_steps=25,
                         random_state=np.random.default_rng(round_seed(0, 0, "evaluate")), domain=BEADS)
    assert agent.curve_[0]["value"] == reference["value"]


# ------------------------------------------------------------------- resume
class _Stop(Exception):
    pass


def test_an_interrupted_run_resumes_without_redoing_finished_rounds_and_gives_the_same_curve(clean, tmp_path):
    clean_out, clean_agent = clean
    out = tmp_path / "resumed"

    def stop_after_round_1(record):
        if record["round"] == 1:
            raise _Stop

    with pytest.raises(_Stop):
        learn(BEADS, out=out, callback=stop_after_round_1, **ST, **TINY)
    finished = _round_files(out)
    assert sorted(finished) == ["round-000.npz", "round-001.npz"] and not (out / ".lock").exists()
    agent = learn(BEADS, out=out, **ST, **TINY)
    assert agent.rounds_loaded_ == [0, 1] and agent.rounds_run_ == [2]
    after = _round_files(out)
    assert {name: after[name] for name in finished} == finished  # untouched
    assert _curve(agent.curve_) == _curve(clean_agent.curve_)
    assert _csv(out) == _csv(clean_out)
    resumed, uninterrupted = (load_npz(d / "rounds" / "round-002.npz", ROUND, FORMAT_VERSION)[1]
                              for d in (out, clean_out))
    assert sorted(resumed) == sorted(uninterrupted)
    for name, array in resumed.items():
        np.testing.assert_array_equal(array, uninterrupted[name])
    # the same call again: nothing to run
    again = learn(BEADS, out=out, **ST, **TINY)
    assert again.rounds_run_ == [] and again.rounds_loaded_ == [0, 1, 2] and again.model_ is None
    # a damaged round file is moved aside and its round runs again, with the same result
    path = out / "rounds" / "round-002.npz"
    path.write_bytes(path.read_bytes()[:200])
    repaired = learn(BEADS, out=out, **ST, **TINY)
    assert repaired.rounds_run_ == [2] and (out / "rounds" / "round-002.npz.corrupt").exists()
    assert _curve(repaired.curve_) == _curve(clean_agent.curve_)


def test_a_run_is_extended_by_more_rounds(clean, tmp_path):
    clean_out, clean_agent = clean
    out = tmp_path / "extended"
    shutil.copytree(clean_out, out)
    agent = learn(BEADS, out=out, **ST, **{**TINY, "rounds": 3})
    assert agent.rounds_loaded_ == [0, 1, 2] and agent.rounds_run_ == [3]
    assert _curve(agent.curve_[:3]) == _curve(clean_agent.curve_)
    assert agent.curve_[3]["steps"] == clean_agent.curve_[2]["steps_after"]
    assert len(_csv(out)) == 4


# ----------------------------------------------------------------- refusals
@pytest.mark.parametrize(("params", "error", "message"), [
    ({"model": "xt"}, TypeError, "model must be an MTFactors or STFactors"),
    ({"rounds": -1}, ValueError, "rounds must be >= 0"),
    ({"episodes_per_round": 0}, ValueError, "episodes_per_round must be >= 1"),
    ({"eval_episodes": 1.5}, TypeError, "eval_episodes must be an int"),
    ({"max_steps": 0}, ValueError, "max_steps must be >= 1"),
    ({"lookahead": {"depth": 2}}, TypeError, "lookahead must be a LookaheadSettings"),
    ({"model_grid": "everything"}, ValueError, "model_grid must be a dict"),
    ({"model_grid": {"n_components": [2]}}, ValueError, "'n_components' is not a parameter of STFactors"),
    ({"model_grid": {"ridge": []}}, ValueError, r"model_grid\['ridge'\] must be a non-empty sequence"),
    ({"model": MTFactors(n_components=20), "model_grid": None}, ValueError,
     "n_components must be <= the number of objects"),
    ({"model": MTFactors(), "model_grid": {"n_components": [2, 40]}}, ValueError,
     "n_components must be <= the number of objects"),
    ({"model": STFactors(ridge=-1.0), "model_grid": None}, ValueError, "ridge must be >= 0"),
    ({"q_function": FittedQ(n_samples=1)}, ValueError, "n_samples must be >= 2"),
    ({"q_function": FittedQ(backend="gpu")}, ValueError, "backend must be one of"),
    ({"q_function": FittedQ(min_samples_leaf=(5, 0))}, ValueError, "min_samples_leaf must be >= 1"),
    ({"q_function": STFactors()}, TypeError, "q_function must be a FittedQ"),
    ({"random_state": -3}, ValueError, "random_state must be >= 0"),
    ({"rounds": 10**9}, ValueError, "of memory"),
])
def test_bad_parameters_are_refused_before_any_work(tmp_path, params, error, message):
    start = time.perf_counter()
    with pytest.raises(error, match=message):
        learn(BEADS, out=tmp_path / "run", **{**TINY, **ST, **params})
    assert time.perf_counter() - start < 2
    assert not (tmp_path / "run").exists()


def test_a_bonus_without_its_weight_takes_the_domains():
    lake_config = OnlineAgent(lookahead=LookaheadSettings(bonus="count")).check_params()
    assert lake_config["lookahead"]["bonus"] == "count" and lake_config["lookahead"]["bonus_beta"] == 0.1
    beads_config = OnlineAgent(BEADS, lookahead=LookaheadSettings(bonus="variance")).check_params()
    assert beads_config["lookahead"]["bonus_beta"] == BEADS.bonus_weights["variance"]
    given = OnlineAgent(BEADS, lookahead=LookaheadSettings(bonus="variance", bonus_beta=0.3)).check_params()
    assert given["lookahead"]["bonus_beta"] == 0.3  # an explicit weight wins

    class NoWeights(BeadsOnAWire):
        bonus_weights = None

    with pytest.raises(ValueError, match=r"bonus_beta must be given for bonus='count'.*NoWeights gives no default"):
        OnlineAgent(NoWeights(), lookahead=LookaheadSettings(bonus="count")).check_params()


def test_the_templates_are_copied_never_changed():
    model, q_function = STFactors(), FittedQ(n_samples=2000, n_iterations=8, min_samples_leaf=5)
    learn(BEADS, model=model, **{**TINY, "rounds": 1, "q_function": q_function})
    assert model.get_params() == STFactors().get_params() and not hasattr(model, "parameters_")
    assert q_function.random_state is None and not hasattr(q_function, "forest_")


def test_directories_of_another_run_or_kind_and_a_second_writer_are_refused(clean, tmp_path):
    clean_out, _ = clean
    with pytest.raises(ValueError, match="holds a learn run with another configuration .*episodes_per_round: 3 "
                                         "there, 4"):
        learn(BEADS, out=clean_out, **ST, **{**TINY, "episodes_per_round": 4})
    with pytest.raises(ValueError, match="needs an int random_state"):
        learn(BEADS, out=tmp_path / "x", **ST, **{**TINY, "random_state": None})
    (tmp_path / "file").write_text("")
    with pytest.raises(ValueError, match="exists and is not a directory"):
        learn(BEADS, out=tmp_path / "file", **ST, **TINY)
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("")
    with pytest.raises(ValueError, match="not empty and not a learn run"):
        learn(BEADS, out=tmp_path / "other", **ST, **TINY)
    lock = RunLock(clean_out)  # another writer holds the lock
    lock.acquire()
    try:
        with pytest.raises(ValueError, match=rf"another learn run \(pid {os.getpid()}\) is writing"):
            learn(BEADS, out=clean_out, **ST, **TINY)
    finally:
        lock.release()
    old = tmp_path / "old"  # a run of an earlier format version
    shutil.copytree(clean_out, old)
    config = (old / "config.json").read_text().replace(f'"version": {FORMAT_VERSION}', '"version": 1')
    (old / "config.json").write_text(config)
    with pytest.raises(ValueError, match="a learn run of format version 1, written by another version"):
        learn(BEADS, out=old, **ST, **TINY)


def test_get_params_and_plot_curves_of_several_runs(clean, tmp_path):
    clean_out, agent = clean
    params = OnlineAgent(BEADS, **TINY).get_params()
    assert params["rounds"] == 2 and params["domain"] is BEADS and "random_state" in params
    assert OnlineAgent(BEADS).set_params(rounds=7).rounds == 7
    plot_learning_curves({"st, seed 0": clean_out, "in memory": agent.curve_}, tmp_path / "both.png",
                         title="two runs")
    assert (tmp_path / "both.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="non-empty dict"):
        plot_learning_curves({}, tmp_path / "none.png")


@pytest.mark.parametrize("bonus", ["count", "variance"])
def test_the_bonus_goes_to_the_gathering_and_leaves_the_evaluation_alone(clean, bonus):
    _, plain = clean
    look = LookaheadSettings(depth=2, n_rollouts=2, bonus=bonus, bonus_beta=0.5)
    agent = learn(BEADS, **ST, **{**TINY, "rounds": 1, "lookahead": look})
    record = agent.curve_[1]
    assert record["bonus"] == bonus and record["bonus_beta"] == 0.5
    # round 1's model and Q-function come from round 0's random data, as without the bonus, and the
    # evaluation episodes plan without it
    assert record["value"] == plain.curve_[1]["value"] and record["success"] == plain.curve_[1]["success"]


# ---------------------------------------------------------------------- CLI
CLI_REFUSALS = [
    (["--episodes-per-round", "0"], "--episodes-per-round must be >= 1, got 0"),
    (["--rounds", "-1"], "--rounds must be >= 0"),
    (["--seed", "-1"], "--seed must be >= 0"),
    (["--beta", "0.5"], "--beta must be None or 0 without a bonus, got 0.5"),
    (["--beta", "nan", "--bonus", "variance"], "--beta must be finite, got nan"),
    (["--beta", "-1", "--bonus", "count"], "--beta must be >= 0.0, got -1.0"),
    (["--method", "st", "--components", "2"], "--components is for --method mt only"),
    (["--components", "0"], "--components must be >= 1"),
    (["--components", "41"], "--components must be <= the number of objects (40), got 41"),
    (["--ridge", "-1"], "--ridge must be >= 0.0"),
    (["--gibbs-samples", "0"], "--gibbs-samples must be >= 1"),
    (["--fqi-samples", "1"], "--fqi-samples must be >= 2"),
    (["--fqi-leaf", "5", "0"], "--fqi-leaf must be >= 1"),
    (["--max-steps", "0"], "--max-steps must be >= 1"),
    (["--rollouts", "0"], "--rollouts must be >= 1"),
    (["--noise-scale", "nan"], "--noise-scale must be finite"),
    (["--episodes-per-round", "100000000000"], "of memory"),
    (["--out", "{tmp}/file"], "exists and is not a directory"),
]


@pytest.mark.parametrize(("argv", "message"), CLI_REFUSALS, ids=[" ".join(a) for a, _ in CLI_REFUSALS])
def test_the_cli_refuses_at_once_with_one_line(tmp_path, capsys, argv, message):
    (tmp_path / "file").write_text("")
    start = time.perf_counter()
    code = main(["learn", "--out", str(tmp_path / "run")] + [part.format(tmp=tmp_path) for part in argv])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert message in err, err
    assert time.perf_counter() - start < 5
    assert not (tmp_path / "run").exists()


def test_the_cli_bonus_takes_the_domains_weight_and_an_explicit_beta_overrides_it(tmp_path, capsys):
    import json

    assert CLI_TINY[:2] == ["--rounds", "2"]
    tiny = ["--rounds", "0", *CLI_TINY[2:]]  # the random round alone: the configuration is what is checked
    for extra, beta in ((["--bonus", "count"], 0.1), (["--bonus", "variance", "--beta", "0.3"], 0.3)):
        out = tmp_path / extra[1]
        assert main(["learn", "--out", str(out)] + tiny + extra) == 0, capsys.readouterr().err
        look = json.loads((out / "config.json").read_text())["config"]["lookahead"]
        assert look["bonus"] == extra[1] and look["bonus_beta"] == beta


def test_plot_curves_draws_several_runs_and_refuses_what_is_not_one(clean, tmp_path, capsys):
    import json

    clean_out, _ = clean
    other = tmp_path / "other"
    shutil.copytree(clean_out, other)
    assert main(["plot-curves", str(clean_out), str(other), "--out", str(tmp_path / "both.png")]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["runs"] == ["clean: st, no bonus, seed 0", "other: st, no bonus, seed 0"]
    assert set(printed["rounds"].values()) == {3}
    assert (tmp_path / "both.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    (tmp_path / "empty").mkdir()
    for argv, message in ((["plot-curves", str(tmp_path / "empty"), "--out", str(tmp_path / "x.png")],
                           "not a learn run"),
                          (["plot-curves", str(clean_out), "--out", str(tmp_path / "x.gif")],
                           "--out must end with .png")):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert message in err and len(err.splitlines()) == 1


def test_the_cli_runs_resumes_and_refuses_another_configuration(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["learn", "--out", str(out), "--seed", "2"] + CLI_TINY) == 0
    printed = capsys.readouterr().out
    assert "3 rounds (3 run, 0 already done)" in printed
    assert len(_csv(out)) == 3 and (out / "curve.png").exists() and (out / "report.md").exists()
    assert main(["learn", "--out", str(out), "--seed", "2"] + CLI_TINY) == 0
    assert "3 rounds (0 run, 3 already done)" in capsys.readouterr().out
    assert main(["learn", "--out", str(out), "--seed", "3"] + CLI_TINY) == 2
    err = capsys.readouterr().err
    assert "holds a learn run with another configuration (--seed: 2 there, 3 now); use another --out" in err
    assert len(err.splitlines()) == 1
    assert main(["learn", "--out", str(out), "--seed", "2"] + CLI_TINY + ["--fqi-samples", "3000"]) == 2  # last wins
    assert "(--fqi-samples: 2000 there, 3000 now)" in capsys.readouterr().err
    # a reproduce run's directory is named as such
    assert main(["reproduce", "--preset", "tiny", "--out", str(out)]) == 2
    assert f"{out} holds a learn run, not a reproduce run" in capsys.readouterr().err


@pytest.mark.slow
def test_a_killed_cli_run_resumes_and_gives_the_uninterrupted_curve(tmp_path):
    command = [sys.executable, "-m", "mtfactors.cli", "learn", "--seed", "0"] + CLI_TINY
    subprocess.run(command + ["--out", str(tmp_path / "clean")], check=True, capture_output=True, timeout=120)
    out = tmp_path / "killed"
    process = subprocess.Popen(command + ["--out", str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while not (out / "rounds" / "round-001.npz").exists():
            assert process.poll() is None and time.monotonic() < deadline, "round 1 never finished"
            time.sleep(0.02)
        process.send_signal(signal.SIGKILL)  # in round 2
        process.wait(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
    finished = _round_files(out)
    resumed = subprocess.run(command + ["--out", str(out)], capture_output=True, text=True, timeout=120)
    assert resumed.returncode == 0, resumed.stderr
    assert f"({3 - len(finished)} run, {len(finished)} already done)" in resumed.stdout
    after = _round_files(out)
    assert {name: after[name] for name in finished} == finished
    assert _csv(out) == _csv(tmp_path / "clean")
    assert not list((out / "rounds").glob("tmp*"))


def test_mt_with_a_fixed_number_of_types_starts_each_round_from_the_previous_types():
    agent = OnlineAgent(BEADS, **MT, **TINY)
    agent.run()
    first, second = agent.curve_[1], agent.curve_[2]
    assert first["types"] is not None and first["round"] == 1 and second["round"] == 2
    np.testing.assert_array_equal(agent.model_.initial_types, first["types"])  # round 2 warm-started from round 1
