"""evaluate: known returns, determinism, batch = one by one, errors; the CLI."""

import json

import numpy as np
import pytest

from mtfactors import LakeCrossing, LakeParams
from mtfactors.cli import main
from mtfactors.planning import FittedQ, GreedyQPolicy, LookaheadPolicy, RandomPolicy, evaluate, summary


class Constant:
    """Always the same action."""

    def __init__(self, action):
        self.action = action

    def act(self, states, rngs):
        return np.full(len(states), self.action, dtype=np.int64)


def empty_lake(**params):
    """The boat alone, no noise: its course has a closed form."""
    return LakeCrossing(LakeParams(n_objects_per_type=(0, 0, 0, 0), noise_std=(0.0,) * 5, **params))


def straight_ahead(goal_distance=None):
    """Step of the first shore (or goal) crossing at full throttle from the
    start (20, 5) heading +d at 0.5: speed v <- v + 0.05 (5 - v)."""
    d, v = 5.0, 0.5
    for t in range(1000):
        d, v = d + v, v + 0.05 * (5.0 - v)
        if goal_distance is not None and abs(d - goal_distance) <= 15.0:
            return t + 1
        if d > 200.0:
            return t + 1
    raise AssertionError("never ends")


def test_full_throttle_hits_the_far_shore():
    domain = empty_lake()
    steps = straight_ahead()
    result = evaluate(Constant(2), n_episodes=3, max_steps=200, random_state=0, domain=domain)
    np.testing.assert_array_equal(result["lengths"], [steps] * 3)
    np.testing.assert_allclose(result["returns"], -(domain.gamma ** (steps - 1)))
    assert not result["success"].any() and result["success_rate"] == 0.0
    assert result["value"] == pytest.approx(-(domain.gamma ** (steps - 1)))


def test_reaching_the_goal_pays_once_and_counts_as_success():
    domain = empty_lake(goal=(20.0, 60.0))
    steps = straight_ahead(goal_distance=60.0)
    result = evaluate(Constant(2), n_episodes=2, random_state=0, domain=domain)
    np.testing.assert_array_equal(result["lengths"], [steps, steps])
    np.testing.assert_allclose(result["returns"], 10.0 * domain.gamma ** (steps - 1))
    assert result["success"].all() and result["success_rate"] == 1.0


def test_truncation_at_max_steps():
    result = evaluate(Constant(0), n_episodes=2, max_steps=7, random_state=0, domain=empty_lake())
    np.testing.assert_array_equal(result["lengths"], [7, 7])
    np.testing.assert_array_equal(result["returns"], [0.0, 0.0])
    assert summary(result)["max_steps"] == 7 and "returns" not in summary(result)


def one_by_one(policy, n_episodes, max_steps, seed, domain):
    """Reference: every episode alone, with the streams evaluate documents."""
    returns, lengths, success = [], [], []
    for episode in np.random.default_rng(seed).spawn(n_episodes):
        init, env, own = episode.spawn(3)
        state = domain.sample_initial(init)[None]
        noise = env.standard_normal((max_steps, domain.n_factors, domain.factor_dim))
        total, reached = 0.0, False
        for t in range(max_steps):
            action = policy.act(state, [own])
            following = domain._transition(state, action, noise[t][None])
            total += domain.gamma**t * domain.reward(state, action, following)[0]
            reached |= bool(domain.at_goal(following)[0])
            state = following
            if domain.terminal(following)[0]:
                break
        returns.append(total)
        lengths.append(t + 1)
        success.append(reached)
    return np.array(returns), np.array(lengths), np.array(success)


@pytest.fixture(scope="module")
def q_function():
    return FittedQ(n_samples=4000, n_iterations=3, n_estimators=2, min_samples_leaf=5, random_state=0).fit(
        LakeCrossing()
    )


def test_batch_equals_one_by_one_random():
    domain = LakeCrossing()
    result = evaluate(RandomPolicy(domain), n_episodes=6, max_steps=60, random_state=5, domain=domain)
    returns, lengths, success = one_by_one(RandomPolicy(domain), 6, 60, 5, domain)
    np.testing.assert_allclose(result["returns"], returns, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(result["lengths"], lengths)
    np.testing.assert_array_equal(result["success"], success)


def test_batch_equals_one_by_one_lookahead_on_the_simulator(q_function):
    domain = LakeCrossing()
    policy = LookaheadPolicy(domain, q_function, depth=2, n_rollouts=2, domain=domain)
    result = evaluate(policy, n_episodes=3, max_steps=25, random_state=9, domain=domain)
    returns, lengths, success = one_by_one(policy, 3, 25, 9, domain)
    np.testing.assert_allclose(result["returns"], returns, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(result["lengths"], lengths)


def test_same_seed_same_result_other_seed_other_result(q_function):
    domain = LakeCrossing()
    policy = GreedyQPolicy(q_function, domain=domain)
    a = evaluate(RandomPolicy(domain), n_episodes=5, max_steps=80, random_state=1, domain=domain)
    b = evaluate(RandomPolicy(domain), n_episodes=5, max_steps=80, random_state=1, domain=domain)
    c = evaluate(RandomPolicy(domain), n_episodes=5, max_steps=80, random_state=2, domain=domain)
    np.testing.assert_array_equal(a["returns"], b["returns"])
    np.testing.assert_array_equal(a["lengths"], b["lengths"])
    assert not np.array_equal(a["lengths"], c["lengths"])
    g1 = evaluate(policy, n_episodes=4, max_steps=50, random_state=3, domain=domain)
    g2 = evaluate(policy, n_episodes=4, max_steps=50, random_state=3, domain=domain)
    np.testing.assert_array_equal(g1["returns"], g2["returns"])


class WrongShape:
    def act(self, states, rngs):
        return np.zeros(len(states) + 1, dtype=np.int64)


def test_bad_inputs():
    with pytest.raises(TypeError, match="policy must provide act"):
        evaluate(object(), n_episodes=1)
    with pytest.raises(ValueError, match="n_episodes must be >= 1"):
        evaluate(Constant(0), n_episodes=0)
    with pytest.raises(TypeError, match="max_steps must be an int"):
        evaluate(Constant(0), max_steps=2.5)
    with pytest.raises(TypeError, match="random_state"):
        evaluate(Constant(0), n_episodes=1, random_state="x")
    with pytest.raises(TypeError, match="domain must provide"):
        evaluate(Constant(0), n_episodes=1, domain=object())
    with pytest.raises(ValueError, match="policy.act must return 2 integer actions"):
        evaluate(WrongShape(), n_episodes=2, max_steps=3, domain=empty_lake())
    with pytest.raises(ValueError, match=r"actions must be in \[0, 4\]"):
        evaluate(Constant(7), n_episodes=1, max_steps=3, domain=empty_lake())


# ------------------------------------------------------------------- CLI
TINY = ["--fqi-samples", "3000", "--fqi-iterations", "2", "--fqi-trees", "2", "--fqi-leaf", "5"]


def test_cli_random_json(capsys):
    assert main(["evaluate", "--policy", "random", "--episodes", "3", "--seed", "4", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    expected = evaluate(RandomPolicy(), n_episodes=3, random_state=np.random.default_rng(4).spawn(5)[4])
    assert out["policy"] == "random" and out["n_episodes"] == 3
    assert out["value"] == pytest.approx(expected["value"])
    assert out["success_rate"] == expected["success_rate"]


def test_cli_plain_fqi_and_true_model(capsys):
    argv = ["evaluate", "--episodes", "2", "--max-steps", "20", "--samples", "400", "--seed", "1", "--json"]
    assert main(argv + ["--policy", "plain-fqi"] + TINY) == 0
    plain = json.loads(capsys.readouterr().out)
    assert plain["policy"] == "plain-fqi" and plain["samples"] == 400
    assert main(argv + ["--policy", "true-model", "--depth", "1", "--rollouts", "1"] + TINY) == 0
    true = json.loads(capsys.readouterr().out)
    assert true["policy"] == "true-model" and 0.0 <= true["success_rate"] <= 1.0
    assert main(argv + ["--policy", "true-model", "--depth", "1", "--rollouts", "2", "--crn", "--noise-scale", "0.5"]
                + TINY) == 0
    crn = json.loads(capsys.readouterr().out)
    assert crn["lookahead"] == {"depth": 1, "n_rollouts": 2, "common_random_numbers": True, "noise_scale": 0.5}
    for option, value in (("--noise-scale", "-1"), ("--depth", "-1"), ("--rollouts", "0"), ("--seed", "-1")):
        assert main(argv + ["--policy", "true-model", option, value] + TINY) == 2
        assert option in capsys.readouterr().err


def test_cli_errors(capsys, tmp_path):
    assert main(["evaluate", "--policy", "random", "--episodes", "0"]) == 2
    assert "--episodes must be >= 1" in capsys.readouterr().err
    missing = tmp_path / "missing.npz"
    assert main(["evaluate", "--policy", "st", "--model", str(missing), "--episodes", "1"] + TINY) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["evaluate", "--policy", "random", "--model", str(missing), "--episodes", "1"]) == 2
    assert "--model" in capsys.readouterr().err
