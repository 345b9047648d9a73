"""The generic lookahead on a poker population: its rollouts draw the opponent's hidden card (and the model's type
sample) from the posterior given what the agent has seen, never the card itself; its value lies between its
rollout policy's and the exact best response's, all on one model."""

import warnings

import numpy as np
import pytest
from sklearn.exceptions import ConvergenceWarning

from benchmarks.poker import hands
from mtfactors.envs.poker import CARD, PopulationPoker, equilibrium_strategy
from mtfactors.models import MTFactors, STFactors
from mtfactors.planning import LookaheadPolicy, RandomPolicy, ZeroQ, evaluate
from mtfactors.planning.opponents import (
    HiddenCardPosterior,
    StrategyPolicy,
    induced_strategy,
    model_strategies,
    respond,
    value_against,
)
from mtfactors.planning.poker_solvers import uniform_strategy

LEDUC = PopulationPoker(game="leduc", n_objects_per_style=(2, 2, 2, 2))
KUHN = PopulationPoker(game="kuhn", n_objects_per_style=(3, 3, 3, 3))
LETTERS = {"f": 0, "c": 1, "b": 2, "r": 2}


def _fit(domain, k, seed=0):
    data = hands(domain, k, k, random_state=seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        return (MTFactors(domain, n_components=4, n_gibbs_samples=6, random_state=seed).fit(data),
                STFactors(domain).fit(data))


@pytest.fixture(scope="module")
def leduc_models():
    return _fit(LEDUC, 40)


def _agent_to_act(domain, n, seed):
    """States of played hands where the agent is to act with a choice."""
    rng = np.random.default_rng(seed)
    opponent = rng.integers(1, domain.n_factors, size=n)
    first = rng.random(n) < 0.5
    states, _, _, _ = domain.play_tables(np.where(first, 0, opponent), np.where(first, opponent, 0), rng)
    choice = domain.legal_actions(states).sum(-1) > 1
    return states[choice]


def _reference_posterior(domain, model, state):
    """P(type sample, opponent card | the agent's view) by enumerating the deals of ranks and replaying the
    betting history's letters (the model's strategies from ``model_strategies``)."""
    from mtfactors.envs.poker import NODE, PARTNER, PUBLIC, SEAT

    game = domain.game
    agent = state[0]
    opponent = int(agent[PARTNER]) - 1
    seat, card, public = int(agent[SEAT]), int(agent[CARD]), int(agent[PUBLIC]) - 1
    history = game.node_history[int(agent[NODE])]
    strategies, _ = model_strategies(model, domain, opponent)
    assignments = getattr(model, "assignments_", None)
    if assignments is None:
        of_sample = [0]
    else:
        types = np.unique(assignments[:, opponent - 1])
        of_sample = [int(np.searchsorted(types, t)) for t in assignments[:, opponent - 1]]
    out = np.zeros((len(of_sample), 3))
    for private, board, chance in zip(game.deal_private, game.deal_public, game.deal_probability, strict=True):
        if private[seat] != card or (public >= 0 and board != public):
            continue
        theirs = int(private[1 - seat])
        for s, index in enumerate(of_sample):
            likelihood, node = 1.0, 0
            for letter in history.replace("/", ""):
                action = LETTERS[letter]
                if game.node_player[node] != seat:
                    code = game.infosets(node, theirs, None if game.name == "kuhn" else int(board))
                    likelihood *= strategies[index, code, action]
                node = int(game.node_children[node, action])
            out[s, theirs] += chance * likelihood
    return out / out.sum()


@pytest.mark.parametrize("game", ["leduc", "kuhn"])
def test_the_posterior_is_bayes_rule_over_the_deals_and_the_betting(game, leduc_models):
    domain, (mt, st) = (LEDUC, leduc_models) if game == "leduc" else (KUHN, _fit(KUHN, 30))
    states = _agent_to_act(domain, 60, seed=1)
    assert len(states) > 20
    for model in (mt, st, domain):
        posterior = HiddenCardPosterior(domain, model).probabilities(states)
        assert posterior.shape == (len(states), int(getattr(model, "n_type_samples", 1)), 3)
        for state, computed in zip(states, posterior, strict=True):
            np.testing.assert_allclose(computed, _reference_posterior(domain, model, state), atol=1e-12)
    # the betting moves the posterior away from the prior (the copies of each rank left) in some states
    from mtfactors.envs.poker import PUBLIC

    ranks = np.arange(3)
    left = (domain.game.deck_size // 3 - (states[:, 0, CARD, None] == ranks)
            - (states[:, 0, PUBLIC, None] - 1 == ranks)).astype(float)
    moved = np.abs(HiddenCardPosterior(domain, mt).probabilities(states).sum(1) - left / left.sum(-1, keepdims=True))
    assert moved.max() > 0.1


def test_the_draws_follow_the_posterior(leduc_models):
    mt, _ = leduc_models
    states = _agent_to_act(LEDUC, 30, seed=2)[:4]
    posterior = HiddenCardPosterior(LEDUC, mt)
    uniform = np.random.default_rng(0).random((len(states), 4000))
    drawn, type_sample = posterior.sample(states, uniform)
    assert drawn.shape == (len(states), 4000) + states.shape[1:] and type_sample.shape == uniform.shape
    expected = posterior.probabilities(states)
    for b, state in enumerate(states):
        opponent = int(state[0, 0]) - 1
        joint = np.zeros(expected.shape[1:])
        np.add.at(joint, (type_sample[b], drawn[b, :, opponent, CARD].astype(int)), 1.0 / 4000)
        np.testing.assert_allclose(joint, expected[b], atol=0.03)
        # nothing else of the state changes
        others = np.ones(states.shape[1:], dtype=bool)
        others[opponent, CARD] = False
        np.testing.assert_array_equal(drawn[b][:, others], np.broadcast_to(state[others], (4000, others.sum())))


@pytest.mark.parametrize("which", ["mt", "st", "simulator"])
def test_the_lookahead_never_reads_the_hidden_card(which, leduc_models):
    model = {"mt": leduc_models[0], "st": leduc_models[1], "simulator": LEDUC}[which]
    policy = LookaheadPolicy(model, ZeroQ(3), depth=LEDUC.max_steps, n_rollouts=3, domain=LEDUC,
                             hidden_posterior=HiddenCardPosterior(LEDUC, model),
                             rollout_policy=RandomPolicy(LEDUC))
    states = _agent_to_act(LEDUC, 40, seed=3)
    swapped = states.copy()
    opponent = states[:, 0, 0].astype(int) - 1
    rows = np.arange(len(states))
    swapped[rows, opponent, CARD] = (swapped[rows, opponent, CARD] + 1) % 3
    scores = policy.scores(states, [np.random.default_rng(i) for i in rows])
    assert np.isfinite(scores).any(axis=-1).all()
    np.testing.assert_array_equal(policy.scores(swapped, [np.random.default_rng(i) for i in rows]), scores)


def test_a_domain_that_hides_entries_needs_a_posterior():
    domain = PopulationPoker(game="kuhn", n_objects_per_style=(1, 1, 1, 1))
    with pytest.raises(ValueError, match="declares hidden_entries: give hidden_posterior"):
        LookaheadPolicy(domain, ZeroQ(3), depth=3, domain=domain)
    with pytest.raises(TypeError, match="hidden_posterior must provide sample"):
        LookaheadPolicy(domain, ZeroQ(3), depth=3, domain=domain, hidden_posterior=object())
    from mtfactors.envs import BeadsOnAWire

    beads = BeadsOnAWire()
    with pytest.raises(ValueError, match="has none"):
        LookaheadPolicy(beads, ZeroQ(beads.n_actions), depth=1, domain=beads,
                        hidden_posterior=HiddenCardPosterior(domain, domain))


def test_one_legal_action_is_taken_without_rollouts(leduc_models):
    mt, _ = leduc_models
    policy = LookaheadPolicy(mt, ZeroQ(3), depth=LEDUC.max_steps, n_rollouts=2, domain=LEDUC,
                             hidden_posterior=HiddenCardPosterior(LEDUC, mt))
    states, _, _, _ = LEDUC.play_tables(np.zeros(20, int), np.arange(1, 21) % 8 + 1, np.random.default_rng(4))
    waiting = states[LEDUC.legal_actions(states).sum(-1) == 1]
    rngs = [np.random.default_rng(i) for i in range(len(waiting))]
    np.testing.assert_array_equal(policy.act(waiting, rngs), 1)
    assert [rng.bit_generator.state for rng in rngs] == [np.random.default_rng(i).bit_generator.state
                                                         for i in range(len(waiting))]


def test_the_strategy_policy_gives_its_probabilities_on_any_batch():
    equilibrium = equilibrium_strategy("leduc")
    policy = StrategyPolicy(LEDUC, (equilibrium, equilibrium))
    states = _agent_to_act(LEDUC, 30, seed=5)
    p = policy.action_probabilities(states)
    np.testing.assert_allclose(p.sum(-1), 1.0)
    assert not (p[~LEDUC.legal_actions(states)] > 0).any()
    stacked = policy.action_probabilities(np.stack([states, states]))
    np.testing.assert_array_equal(stacked, np.stack([p, p]))


def test_the_lookahead_lies_between_its_rollout_policy_and_the_best_response():
    # Kuhn, MT-factors on 30 hands per opponent: every opponent's exact values of the uniform rollout policy and
    # of the Bayesian best response to the model, and the lookahead's induced strategy (unbiased), on one model
    mt, _ = _fit(KUHN, 30, seed=1)
    lookahead = LookaheadPolicy(mt, ZeroQ(3), depth=KUHN.max_steps, n_rollouts=16, domain=KUHN,
                                rollout_policy=RandomPolicy(KUHN), common_random_numbers=True,
                                hidden_posterior=HiddenCardPosterior(KUHN, mt))
    uniform = (uniform_strategy(KUHN.game, 0), uniform_strategy(KUHN.game, 1))
    opponents = range(1, KUHN.n_factors)
    base = np.mean([value_against(KUHN, uniform, o) for o in opponents])
    best = np.mean([value_against(KUHN, respond(KUHN, *model_strategies(mt, KUHN, o)), o) for o in opponents])
    planned = np.mean([value_against(KUHN, induced_strategy(lookahead, KUHN, o, 4, random_state=o), o)
                       for o in opponents])
    # (the response is optimal against the model, not the truth: the lookahead can pass it by the model's errors only)
    assert base + 0.1 < planned < best + 0.02, (base, planned, best)

    # played hands against the true opponents agree with the induced strategy's exact value
    opponent = 4
    strategy = induced_strategy(lookahead, KUHN, opponent, 20, random_state=0)

    class Against(PopulationPoker):
        def sample_initial(self, rng, batch_shape=()):
            shape = tuple(np.atleast_1d(batch_shape))
            first = rng.random(shape) < 0.5
            return self.tables(np.where(first, 0, opponent), np.where(first, opponent, 0), rng)

    table = Against(game="kuhn", n_objects_per_style=(3, 3, 3, 3))
    played = evaluate(LookaheadPolicy(mt, ZeroQ(3), depth=3, n_rollouts=16, domain=table,
                                      rollout_policy=RandomPolicy(table), common_random_numbers=True,
                                      hidden_posterior=HiddenCardPosterior(table, mt)),
                      n_episodes=3000, max_steps=3, random_state=2, domain=table)
    exact = value_against(KUHN, strategy, opponent)
    assert abs(played["value"] - exact) < 4 * played["returns"].std() / np.sqrt(3000) + 0.02
