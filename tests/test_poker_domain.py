"""PopulationPoker: a population of poker opponents as an object-factored domain with categorical factors."""

import warnings

import numpy as np
import pytest
from scipy.stats import chisquare
from sklearn.exceptions import ConvergenceWarning

from benchmarks.poker import hands
from mtfactors.domain import Domain, check_provides
from mtfactors.envs.poker import ACTION, CARD, NODE, PUBLIC, PopulationPoker
from mtfactors.models import MTFactors, STFactors, load_model, most_frequent_assignment, type_recovery
from mtfactors.planning import RandomPolicy, evaluate

LEDUC = PopulationPoker()
KUHN = PopulationPoker(game="kuhn", n_objects_per_style=(2, 2, 2, 2))



def test_it_is_a_domain_of_categorical_factors():
    check_provides(LEDUC, Domain, "domain")
    assert LEDUC.n_factors == 41 and LEDUC.entry_kinds[ACTION] == ("categorical", 3)
    assert sorted(np.bincount(LEDUC.object_types)[1:]) == [10, 10, 10, 10]
    # every individual's strategy is a distribution over the legal actions of each information set
    legal = LEDUC.game.infoset_legal
    exists = LEDUC.game.infoset_exists
    tables = LEDUC.strategies[1:]
    np.testing.assert_allclose(tables[..., exists, :].sum(-1), 1.0)
    assert np.all(tables[..., ~legal] == 0)
    assert PopulationPoker.from_config(KUHN.to_config()).to_config() == KUHN.to_config()
    with pytest.raises(ValueError, match="game must be one of"):
        PopulationPoker(game="holdem")


def test_the_opponent_to_act_has_the_only_learned_row_and_the_agent_a_no_op():
    states = LEDUC.sample_initial(np.random.default_rng(0), (200,))
    dependency = LEDUC.dependency(states)
    legal = LEDUC.legal_actions(states)
    agent_first = states[:, 0, 1] == 0
    # the agent to act: no learned row, the game's legal actions; else the opponent's row (f, 0) and the no-op
    assert np.all(dependency[agent_first] == -1)
    np.testing.assert_array_equal(legal[agent_first], np.broadcast_to([False, True, True], legal[agent_first].shape))
    rows = np.argwhere(dependency[~agent_first, :, 0] >= 0)
    assert rows.shape[0] == (~agent_first).sum()
    assert np.all(dependency[~agent_first][rows[:, 0], rows[:, 1], 1] == 0)
    np.testing.assert_array_equal(legal[~agent_first], np.broadcast_to([False, True, False], legal[~agent_first].shape))


def test_hands_end_and_pay_the_agent():
    rng = np.random.default_rng(1)
    states = LEDUC.sample_initial(rng, (500,))
    total = np.zeros(500)
    done = np.zeros(500, dtype=bool)
    for _ in range(LEDUC.max_steps):
        actions = RandomPolicy(LEDUC).act(states, rng)
        following = LEDUC.step(states, actions, rng)
        total += np.where(done, 0.0, LEDUC.reward(states, actions, following))
        done |= LEDUC.terminal(following)
        states = np.where(done[:, None, None], states, following)
    assert done.all()
    assert set(np.unique(np.abs(total))) <= {0.0, 1.0, 3.0, 5.0, 7.0, 9.0, 11.0, 13.0}
    result = evaluate(RandomPolicy(LEDUC), n_episodes=50, max_steps=8, random_state=2, domain=LEDUC)
    assert (result["lengths"] <= 8).all() and np.isfinite(result["value"])


def test_the_step_is_batched_and_driven_by_its_noise():
    states = LEDUC.sample_uniform(np.random.default_rng(3), (12,))
    actions = np.random.default_rng(4).integers(0, 3, size=12)
    noise = np.random.default_rng(5).standard_normal(states.shape)
    batch = LEDUC.transition_with_noise(states, actions, noise)
    one = np.stack([LEDUC.transition_with_noise(states[i], actions[i], noise[i]) for i in range(12)])
    np.testing.assert_array_equal(batch, one)
    np.testing.assert_array_equal(LEDUC.step(states, actions, 6), LEDUC.step(states, actions, 6))


def test_opponents_draw_their_strategies_and_the_public_card_is_fair():
    # an opponent to act at the first node: 20,000 draws against its strategy
    state = LEDUC.tables(np.array([5]), np.array([0]), np.random.default_rng(0))[0]
    probabilities = LEDUC.action_probabilities(state)
    drawn = LEDUC.step(np.broadcast_to(state, (20000,) + state.shape), np.ones(20000, dtype=int), 7)
    counts = np.bincount(drawn[:, 5, ACTION].astype(int), minlength=3)
    legal = probabilities > 0
    assert chisquare(counts[legal], probabilities[legal] * 20000).pvalue > 1e-3 and counts[~legal].sum() == 0
    # the end of round 1 (check, check) deals the public card among the four cards left
    state = LEDUC.tables(np.array([0]), np.array([3]), np.random.default_rng(1))[0]
    after = LEDUC.step(state, 1, 0)  # the agent checks
    after[3, ACTION] = 1.0
    batch = np.broadcast_to(after, (20000,) + after.shape)
    noise = np.random.default_rng(8).standard_normal(batch.shape)
    both = LEDUC.complete(batch, np.ones(20000, dtype=int), batch, noise)
    public = both[:, 0, PUBLIC].astype(int) - 1
    assert np.all(both[:, 0, NODE] == LEDUC.game.code("cc/")) or np.all(both[:, 0, NODE] >= 6)
    left = 2 - np.bincount(state[[0, 3], CARD].astype(int), minlength=3)
    assert chisquare(np.bincount(public, minlength=3), left / left.sum() * 20000).pvalue > 1e-3


def fit(model, data):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        return model.fit(data)


def test_mt_factors_finds_the_styles_and_beats_st(tmp_path):
    data = hands(LEDUC, 10, 10, random_state=0)  # 10 hands against the agent and 10 watched, each
    test = hands(LEDUC, 10, 10, random_state=1)
    mt = fit(MTFactors(LEDUC, random_state=0), data)
    st = STFactors(LEDUC).fit(data)
    assert mt.family_.name == "categorical" and mt.family_.contexts.n_contexts(2) == 432
    assert type_recovery(most_frequent_assignment(mt.assignments_), LEDUC.object_types) == 1.0
    assert mt.log_likelihood(test).sum() > st.log_likelihood(test).sum() + 200
    # only the actor's action is learned: the other rows add nothing
    rows = mt.row_log_likelihood(test)
    assert np.all((rows != 0).sum(axis=1) <= 1)
    path = tmp_path / "mt.npz"
    mt.save(path)
    np.testing.assert_array_equal(load_model(path, domain=LEDUC).log_likelihood(test), mt.log_likelihood(test))
    # the model steps a hand as the simulator does: a learned draw, then the rules
    states = LEDUC.sample_initial(np.random.default_rng(2), (50,))
    actions = np.where(states[:, 0, 1] == 0, 2, 1)  # the agent bets at its turn, else the no-op
    following = mt.sample_next(states, actions, 3)
    # the node moves by the actor's action (the agent's, or the opponent's learned draw), at both seated players
    node = following[:, 0, NODE].astype(int)
    first = states[:, 0, 1] == 0
    np.testing.assert_array_equal(node[first], LEDUC.game.node_children[0, 2])
    drawn = following[np.arange(50), states[:, 0, 0].astype(int) - 1, ACTION].astype(int)
    np.testing.assert_array_equal(node[~first], LEDUC.game.node_children[0, drawn[~first]])
    opponent = states[:, 0, 0].astype(int) - 1
    np.testing.assert_array_equal(following[np.arange(50), opponent, NODE], following[:, 0, NODE])


def test_kuhn_is_the_small_mode():
    data = hands(KUHN, 40, 40, random_state=0)
    mt = fit(MTFactors(KUHN, random_state=0), data)
    assert type_recovery(most_frequent_assignment(mt.assignments_), KUHN.object_types) == 1.0
    assert KUHN.max_steps == 3 and KUHN.game.n_nodes == 4


def test_an_individual_plays_every_partner_alike_without_partner_effects():
    plain = PopulationPoker(game="kuhn", partner_effects=False)
    tables = plain.strategies[1:]
    np.testing.assert_allclose(tables, np.broadcast_to(tables[:, :1], tables.shape))
    # with them, its deviation from its style is the same against every partner: the ratio to the style's
    effects = PopulationPoker(game="kuhn")
    assert not np.allclose(effects.strategies[1:, 1], effects.strategies[1:, 2])
    # a newcomer in a slot: its style and strategies, the rest unchanged
    other = PopulationPoker(game="kuhn", individual_seed=5, shuffle_seed=5)
    world = effects.with_newcomer(3, other)
    np.testing.assert_array_equal(world.strategies[3], other.strategies[3])
    np.testing.assert_array_equal(world.strategies[4], effects.strategies[4])
    assert world.object_types[3] == other.object_types[3] and effects.object_types is not world.object_types
