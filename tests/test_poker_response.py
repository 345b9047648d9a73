"""The best response to a learned model of a poker opponent, scored exactly against its true strategy."""

import warnings

import numpy as np
import pytest
from sklearn.exceptions import ConvergenceWarning

from mtfactors.envs.poker import PopulationPoker, equilibrium_strategy
from mtfactors.models import MTFactors, STFactors
from mtfactors.planning.opponents import infoset_states, model_strategies, respond, true_strategy, value_against
from mtfactors.planning.poker_solvers import best_response, expected_value

KUHN = PopulationPoker(game="kuhn", n_objects_per_style=(3, 3, 3, 3))

def hands(domain, *args, **kwargs):
    """``domain.play_hands(...)`` as the models' Transitions."""
    from mtfactors import Transitions

    return Transitions(*domain.play_hands(*args, **kwargs), object_types=domain.object_types,
                       domain=domain.to_config())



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
