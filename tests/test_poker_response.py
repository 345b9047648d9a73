"""The best response to a learned model of a poker opponent, scored exactly against its true strategy."""

import warnings

import numpy as np
import pytest
from sklearn.exceptions import ConvergenceWarning

from benchmarks.poker import hands
from mtfactors.envs.poker import PopulationPoker, equilibrium_strategy
from mtfactors.models import MTFactors, STFactors
from mtfactors.planning.opponents import infoset_states, model_strategies, respond, true_strategy, value_against
from mtfactors.planning.poker_solvers import best_response, expected_value

KUHN = PopulationPoker(game="kuhn", n_objects_per_style=(3, 3, 3, 3))



@pytest.fixture(scope="module")
def fitted():
    data = hands(KUHN, 200, 50, random_state=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        return {"mt": MTFactors(KUHN, n_components=4, random_state=0).fit(data), "st": STFactors(KUHN).fit(data)}


def test_the_information_set_states_are_the_opponents_view():
    codes, states = infoset_states(KUHN, 3)
    assert codes.size == int(KUHN.game.infoset_exists.sum()) == 12
    # the opponent is to act at every one of them, and its information set is the code
    dependency = KUHN.dependency(states)
    np.testing.assert_array_equal(dependency[np.arange(codes.size), 3, 0], 3)
    np.testing.assert_array_equal(KUHN.context_map.encode(states[:, 3][:, None], np.ones(codes.size, int)), codes)


def test_a_well_fitted_model_gives_the_opponents_strategy(fitted):
    # 200 hands against the agent per opponent: MT's tables (its style's, pooled over 3 members) within 0.2 of the
    # opponent's own at every information set, and closer on average than ST's (its own rows only)
    truth = true_strategy(KUHN, 5)
    exists = KUHN.game.infoset_exists
    error = {}
    for name, model in fitted.items():
        strategies, weights = model_strategies(model, KUHN, 5)
        assert abs(weights.sum() - 1) < 1e-12
        mixed = np.tensordot(weights, strategies, axes=1)
        np.testing.assert_allclose(mixed[exists].sum(-1), 1.0)
        error[name] = np.abs(mixed[exists] - truth[exists]).max(axis=1)
    assert error["mt"].max() < 0.2 and error["mt"].mean() < error["st"].mean()


def test_the_values_are_exact_and_ordered(fitted):
    opponent = 7
    truth = true_strategy(KUHN, opponent)
    ceiling = value_against(KUHN, respond(KUHN, truth[None]), opponent)
    # the value from both seats is the mean of the two exact expected values
    br0 = best_response(KUHN.game, 0, truth)[0]
    br1 = best_response(KUHN.game, 1, truth)[0]
    assert abs(ceiling - 0.5 * (expected_value(KUHN.game, br0, truth) - expected_value(KUHN.game, truth, br1))) < 1e-12
    equilibrium = equilibrium_strategy("kuhn")
    floor = value_against(KUHN, (equilibrium, equilibrium), opponent)
    mt = value_against(KUHN, respond(KUHN, *model_strategies(fitted["mt"], KUHN, opponent)), opponent)
    assert floor - 1e-9 <= ceiling and mt <= ceiling + 1e-9 and mt > floor
    with pytest.raises(ValueError, match="opponent must be"):
        model_strategies(fitted["mt"], KUHN, 0)


def test_the_strategy_policy_plays_the_exact_value_and_never_reads_the_hidden_card(fitted):
    from mtfactors.envs.poker import CARD
    from mtfactors.planning import evaluate
    from mtfactors.planning.opponents import StrategyPolicy

    opponent = 4
    response = respond(KUHN, *model_strategies(fitted["mt"], KUHN, opponent))
    policy = StrategyPolicy(KUHN, response)
    # the hidden card: permuting the opponent's card never changes the agent's action
    states = KUHN.tables(np.r_[np.zeros(30, int), np.full(30, opponent)], np.r_[np.full(30, opponent),
                                                                             np.zeros(30, int)],
                         np.random.default_rng(0))
    base = policy.act(states, [np.random.default_rng(i) for i in range(60)])
    swapped = states.copy()
    swapped[:, opponent, CARD] = (swapped[:, opponent, CARD] + 1) % 3
    np.testing.assert_array_equal(policy.act(swapped, [np.random.default_rng(i) for i in range(60)]), base)

    # simulated hands against the true opponent agree with the exact value (seats alternating)
    class Against(type(KUHN)):
        def sample_initial(self, rng, batch_shape=()):
            n = int(np.prod(batch_shape)) if batch_shape else 1
            first = rng.random(n) < 0.5
            states = self.tables(np.where(first, 0, opponent), np.where(first, opponent, 0), rng)
            return states.reshape(tuple(np.atleast_1d(batch_shape)) + states.shape[1:]) if batch_shape else states[0]

    table = Against(game="kuhn", n_objects_per_style=(3, 3, 3, 3))
    result = evaluate(StrategyPolicy(table, response), n_episodes=4000, max_steps=3, random_state=1, domain=table)
    exact = value_against(KUHN, response, opponent)
    assert abs(result["value"] - exact) < 4 * result["returns"].std() / np.sqrt(4000)
