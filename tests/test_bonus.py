"""The exploration bonus (beyond the paper, whose Sec. 6.2 proposes it and leaves the details open): the
models' ``uncertainty`` and the lookahead's ``bonus``."""

import numpy as np
import pytest
from synthetic_domain import BeadsOnAWire
from test_lookahead import GAMMA, MOVES, Line, LinearQ, LineModel, state

from mtfactors import LakeCrossing, collect_uniform
from mtfactors.features import FeatureMap
from mtfactors.models import MTFactors, STFactors, load_model
from mtfactors.planning import FittedQ, LookaheadPolicy, evaluate

LAKE = LakeCrossing()
BEADS = BeadsOnAWire()
SIZES = (200, 800, 3200)


def _mt(domain=None, **kwargs):
    settings = dict(n_components=2, ridge=1.0, n_gibbs_samples=3, random_state=0)
    return MTFactors(domain, **{**settings, **kwargs})


@pytest.fixture(scope="module")
def lake_big():
    return collect_uniform(SIZES[-1], random_state=0)


@pytest.fixture(scope="module")
def held_out():
    return collect_uniform(150, random_state=77)


@pytest.fixture(scope="module")
def lake_series(lake_big):
    """ST- and MT-factors on the first 200, 800, 3200 transitions of one data set (nested)."""
    subsets = [lake_big.subset(np.arange(size)) for size in SIZES]
    return {"st": [STFactors(ridge=1.0).fit(data) for data in subsets],
            "mt": [_mt().fit(data) for data in subsets]}


@pytest.fixture(scope="module")
def lake_models(lake_series):
    """The models fitted on 800 transitions."""
    return {kind: models[1] for kind, models in lake_series.items()}


@pytest.fixture(scope="module")
def lake_q():
    return FittedQ(n_samples=4000, n_iterations=2, n_estimators=2, min_samples_leaf=5, random_state=0).fit(LAKE)


# ----------------------------------------------------------------- the models
@pytest.mark.parametrize("kind", ["count", "variance"])
@pytest.mark.parametrize("method", ["st", "mt"])
def test_the_bonus_falls_as_rows_are_added(lake_series, held_out, method, kind):
    values = [model.uncertainty(held_out.states, held_out.actions, kind=kind) for model in lake_series[method]]
    means = [float(value.mean()) for value in values]
    assert means[0] > means[1] > means[2] > 0, means
    if method == "st":
        # Nested data: every tuple's Gram matrix only grows (a PSD term is added), and a tuple
        # without a model (Phi'Phi = 0) has the largest variance: no row's uncertainty rises.
        for smaller, larger in zip(values, values[1:], strict=False):
            assert np.all(larger <= smaller * (1 + 1e-9) + 1e-12)


def test_counts_are_the_rows_of_the_fit(lake_models):
    st, mt = lake_models["st"], lake_models["mt"]
    rows = 800 * LAKE.n_factors
    assert sum(float(count.sum()) for count in st.row_counts_.values()) == rows
    for length in st.row_counts_:
        np.testing.assert_array_equal(st.row_counts_[length], st.n_rows_[length])
    # MT: rows per type sample (weight 1/K per row and sample): every row counted once on average
    np.testing.assert_allclose(sum(float(count.sum()) for count in mt.row_counts_.values()), rows)
    for length, count in mt.row_counts_.items():
        assert np.all((count > 0) == mt.fitted_[length])


def _naive_rows(domain, states, actions):
    """Every (sample, factor) row: its full tuple h and phi(x_h, a), one by one."""
    features = FeatureMap.for_domain(domain)
    dependency = domain.dependency(states)
    for n in range(states.shape[0]):
        for f in range(domain.n_factors):
            h = tuple(int(v) for v in dependency[n, f] if v >= 0)
            yield n, f, h, features.transform(states[n, list(h)][None], actions[n : n + 1])[0]


def _naive_variance(phi, gram, ridge):
    if gram is None:
        return phi @ phi / ridge
    return phi @ np.linalg.solve(gram + ridge * np.eye(phi.size), phi)


@pytest.mark.parametrize("ridge", [0.1, 1.0])
def test_st_uncertainty_equals_a_naive_reference(ridge):
    train = collect_uniform(40, random_state=4, domain=BEADS)  # few: some tuples of the query are unseen
    query = collect_uniform(30, random_state=5, domain=BEADS)
    model = STFactors(BEADS, ridge=ridge).fit(train)
    gram, count = {}, {}
    for _, _, h, phi in _naive_rows(BEADS, train.states, train.actions):
        gram[h] = gram.get(h, 0.0) + np.outer(phi, phi)
        count[h] = count.get(h, 0) + 1
    count_form = model.uncertainty(query.states, query.actions, kind="count")
    variance = model.uncertainty(query.states, query.actions, kind="variance")
    unseen = 0
    for n, f, h, phi in _naive_rows(BEADS, query.states, query.actions):
        unseen += h not in count
        assert count_form[n, f] == pytest.approx(1 / np.sqrt(count.get(h, 0) + 1), rel=1e-12)
        assert variance[n, f] == pytest.approx(_naive_variance(phi, gram.get(h), ridge), rel=1e-8)
    assert unseen > 0  # the query has tuples never seen: n = 0, Phi'Phi = 0


def test_mt_uncertainty_equals_a_naive_reference():
    train = collect_uniform(200, random_state=6, domain=BEADS)
    query = collect_uniform(30, random_state=7, domain=BEADS)
    ridge = 0.1
    model = _mt(BEADS, ridge=ridge, n_gibbs_samples=4).fit(train)
    types = np.concatenate([np.zeros((model.n_type_samples, 1), dtype=int), model.assignments_], axis=1)
    k_samples = types.shape[0]
    gram, count = {}, {}  # by tuple of types, averaged over the K samples (App. B's K-summed Gram / K)
    for _, _, h, phi in _naive_rows(BEADS, train.states, train.actions):
        for k in range(k_samples):
            c = tuple(types[k, list(h)])
            gram[c] = gram.get(c, 0.0) + np.outer(phi, phi) / k_samples
            count[c] = count.get(c, 0.0) + 1.0 / k_samples
    per_sample = {kind: np.stack([model.uncertainty(query.states, query.actions, kind=kind, type_sample=k)
                                  for k in range(k_samples)]) for kind in ("count", "variance")}
    for n, f, h, phi in _naive_rows(BEADS, query.states, query.actions):
        for k in range(k_samples):
            c = tuple(types[k, list(h)])
            assert per_sample["count"][k, n, f] == pytest.approx(1 / np.sqrt(count.get(c, 0.0) + 1), rel=1e-12)
            expected = _naive_variance(phi, gram.get(c), ridge)
            assert per_sample["variance"][k, n, f] == pytest.approx(expected, rel=1e-8)
    # without a type sample: the mean over the stored samples
    for kind in ("count", "variance"):
        np.testing.assert_allclose(model.uncertainty(query.states, query.actions, kind=kind),
                                   per_sample[kind].mean(axis=0), rtol=1e-12)


def test_mt_with_a_given_type_sample_per_batch_element(lake_models, held_out):
    mt = lake_models["mt"]
    states, actions = held_out.states[:12], held_out.actions[:12]
    samples = np.arange(12) % mt.n_type_samples
    together = mt.uncertainty(states, actions, kind="variance", type_sample=samples)
    for n in range(12):
        alone = mt.uncertainty(states[n], actions[n], kind="variance", type_sample=samples[n])
        np.testing.assert_allclose(together[n], alone, rtol=1e-12)


@pytest.mark.parametrize("kind", ["count", "variance"])
@pytest.mark.parametrize("method", ["st", "mt"])
def test_shapes_for_batch_shapes(lake_models, held_out, method, kind):
    model = lake_models[method]
    states, actions = held_out.states[:6], held_out.actions[:6]
    flat = model.uncertainty(states, actions, kind=kind, type_sample=0)
    assert flat.shape == (6, LAKE.n_factors) and np.all(flat >= 0)
    single = model.uncertainty(states[0], actions[0], kind=kind, type_sample=0)
    assert single.shape == (LAKE.n_factors,)
    np.testing.assert_allclose(single, flat[0], rtol=1e-12)
    grid = model.uncertainty(states.reshape(2, 3, *states.shape[1:]), actions.reshape(2, 3), kind=kind,
                             type_sample=np.zeros((2, 1), dtype=int))
    assert grid.shape == (2, 3, LAKE.n_factors)
    np.testing.assert_allclose(grid.reshape(6, -1), flat, rtol=1e-12)
    empty = model.uncertainty(np.zeros((0, 4) + states.shape[1:]), np.zeros((0, 4), dtype=int), kind=kind)
    assert empty.shape == (0, 4, LAKE.n_factors)
    if kind == "count":
        assert np.all(flat <= 1.0)


def test_model_errors(lake_models, held_out, tmp_path):
    st, mt = lake_models["st"], lake_models["mt"]
    states, actions = held_out.states[:3], held_out.actions[:3]
    with pytest.raises(ValueError, match="kind must be one of 'count', 'variance'"):
        st.uncertainty(states, actions, kind="ucb")
    with pytest.raises(ValueError, match="not fitted yet"):
        STFactors().uncertainty(states, actions)
    with pytest.raises(ValueError, match=r"type_sample must be in \[0, 2\]"):
        mt.uncertainty(states, actions, type_sample=3)
    with pytest.raises(ValueError, match="states must have shape"):
        st.uncertainty(states[:, :3], actions)
    # Read from a file: ST keeps its row counts, the Gram matrices (and MT's counts) are not in the file.
    st.save(tmp_path / "st.npz")
    mt.save(tmp_path / "mt.npz")
    st_loaded, mt_loaded = load_model(tmp_path / "st.npz"), load_model(tmp_path / "mt.npz")
    np.testing.assert_array_equal(st_loaded.uncertainty(states, actions), st.uncertainty(states, actions))
    with pytest.raises(ValueError, match="needs gram_.*refit"):
        st_loaded.uncertainty(states, actions, kind="variance")
    with pytest.raises(ValueError, match="needs row_counts_.*refit"):
        mt_loaded.uncertainty(states, actions)


def test_the_fits_regulariser_even_after_set_params(lake_big, held_out):
    model = STFactors(ridge=1.0).fit(lake_big.subset(np.arange(300)))
    before = model.uncertainty(held_out.states, held_out.actions, kind="variance")
    model.set_params(ridge=0.01)  # not refitted: the Gram matrices were regularised with 1
    np.testing.assert_array_equal(model.uncertainty(held_out.states, held_out.actions, kind="variance"), before)


# ------------------------------------------------------------- the lookahead
class UncertainLine(LineModel):
    """LineModel with a constant uncertainty of 1 per factor; records the rows asked about."""

    def __init__(self):
        super().__init__()
        self.asked = []

    def uncertainty(self, states, actions, *, kind="count", type_sample=None):
        self.asked.append((np.array(states), np.array(actions), kind))
        return np.ones(np.shape(states)[:-1])


@pytest.mark.parametrize("beta", [0.0, 0.3, 2.0])
def test_the_bonus_is_discounted_and_earned_while_alive(beta):
    # Per step 2 factors x 1 x beta, from the step's state, discounted like the reward, up to and including
    # the step into a terminal state; none after it and none at the leaf (max Q).
    b = 2 * beta
    policy = LookaheadPolicy(UncertainLine(), LinearQ(+1), depth=5, n_rollouts=2, domain=Line(), bonus="count",
                             bonus_beta=beta)
    expected = [GAMMA**3 + b * (1 + GAMMA + GAMMA**2 + GAMMA**3),  # stays, then up: goal at step 3
                GAMMA**2 + b * (1 + GAMMA + GAMMA**2),  # up: goal at step 2
                -1.0 + b]  # down: the trap at once
    np.testing.assert_allclose(policy.scores(state(0.0), 0), [expected])
    leaf = LookaheadPolicy(UncertainLine(), LinearQ(+1), depth=2, n_rollouts=1, domain=Line(), bonus="variance",
                           bonus_beta=beta)
    x2 = 0.5 + MOVES + 1.0
    np.testing.assert_allclose(leaf.scores(state(0.5), 0), [GAMMA**2 * (x2 + 1.0) + b * (1 + GAMMA)])
    if beta:
        first, second = leaf.model.asked[0], leaf.model.asked[1]
        assert first[2] == "variance"
        np.testing.assert_array_equal(first[1][0, :, 0], [0, 1, 2])  # step 0: the scored actions
        np.testing.assert_array_equal(first[0][0, :, 0, 0, 0], [0.5, 0.5, 0.5])  # from the current state
        np.testing.assert_array_equal(second[0][0, :, 0, 0, 0], 0.5 + MOVES)  # step 1: from the next
    else:
        assert leaf.model.asked == []  # off: never asked


def _reference_scores(policy, states, rngs, bonus=None, beta=0.0):
    """``LookaheadPolicy.scores`` as it was before the bonus (a copy of its loop), plus the documented bonus
    when ``bonus`` is given: ``beta * sum_f uncertainty`` of each step's rows, discounted, while alive."""
    domain = policy.domain
    batch = states.shape[0]
    n_actions, n_rollouts, depth = domain.n_actions, policy.n_rollouts, policy.depth
    shape = (batch, n_actions, n_rollouts)
    n_types = int(getattr(policy.model, "n_type_samples", 1))
    type_sample, noise, _ = policy._draw(rngs, batch, n_types, True)
    current = np.broadcast_to(states[:, None, None], shape + states.shape[1:])
    actions = np.broadcast_to(np.arange(n_actions)[None, :, None], shape)
    total, alive, discount = np.zeros(shape), np.ones(shape, dtype=bool), 1.0
    for t in range(depth):
        following = policy.model.transition_with_noise(current, actions, np.ascontiguousarray(noise[:, t]),
                                                       type_sample=type_sample)
        following = np.asarray(following, dtype=float)
        reward = np.asarray(domain.reward(current, actions, following), dtype=float)
        if bonus is not None:
            reward = reward + beta * policy.model.uncertainty(current, actions, kind=bonus,
                                                              type_sample=type_sample).sum(-1)
        total += np.where(alive, discount * reward, 0.0)
        alive &= ~np.asarray(domain.terminal(following), dtype=bool)
        discount *= domain.gamma
        q = policy.q_function.q_values(following[..., 0, :])
        if t + 1 < depth:
            actions = q.argmax(axis=-1)
        current = following
    total += np.where(alive, discount * q.max(axis=-1), 0.0)
    return total.sum(axis=-1) / n_rollouts


@pytest.mark.parametrize("common", [False, True])
@pytest.mark.parametrize("method", ["st", "mt"])
def test_off_is_bit_identical_to_no_bonus_and_to_the_lookahead_before_it(lake_models, lake_q, method, common):
    model = lake_models[method]
    states = LAKE.sample_initial(3, (3,))
    states[:, 0, :2] = [[20, 5], [100, 100], [60, 140]]

    def scores(**bonus):
        policy = LookaheadPolicy(model, lake_q, depth=3, n_rollouts=3, domain=LAKE, common_random_numbers=common,
                                 **bonus)
        return policy, policy.scores(states, [np.random.default_rng(s) for s in (1, 2, 3)])

    def rngs():
        return [np.random.default_rng(s) for s in (1, 2, 3)]

    policy, plain = scores()
    for bonus in ({"bonus": None}, {"bonus": None, "bonus_beta": 0.0}, {"bonus": "count", "bonus_beta": 0.0},
                  {"bonus": "variance", "bonus_beta": 0.0}):
        np.testing.assert_array_equal(scores(**bonus)[1], plain)
    np.testing.assert_array_equal(_reference_scores(policy, states, rngs()), plain)
    # on: the documented bonus, with each rollout's own type sample
    for kind in ("count", "variance"):
        on, values = scores(bonus=kind, bonus_beta=0.1)
        assert np.all(values > plain)
        np.testing.assert_allclose(values, _reference_scores(on, states, rngs(), kind, 0.1), rtol=1e-12)


def _boat_in_the_middle(neighbours):
    """The boat at (100, 100), at rest, with ``neighbours`` objects at rest within the interaction radius and
    the others at least 30 away."""
    start = LAKE.sample_initial(11, (1,))[0]
    start[0, :2], start[0, 2:4] = 100.0, 0.0
    close = np.flatnonzero(np.linalg.norm(start[1:, :2] - 100.0, axis=1) < 30) + 1
    start[close, :2] = np.c_[10.0 + 5 * np.arange(close.size), np.full(close.size, 10.0)]
    for f, position in zip(range(1, neighbours + 1), [(102.0, 101.0), (98.5, 102.0)], strict=False):
        start[f, :2], start[f, 2:4] = position, 0.0
    return start


@pytest.mark.parametrize("kind", ["count", "variance"])
def test_scores_grow_with_beta_most_near_rare_interactions(lake_models, lake_q, kind):
    model = lake_models["st"]
    near, far = _boat_in_the_middle(2), _boat_in_the_middle(0)
    assert np.all(LAKE.dependency(near)[0] >= 0) and np.all(LAKE.dependency(far)[0, 1:] < 0)  # a triple; alone
    betas = [0.0, 0.5, 1.0, 2.0]
    gain = {}
    for name, start in (("near", near), ("far", far)):
        runs = [LookaheadPolicy(model, lake_q, depth=3, n_rollouts=2, domain=LAKE, bonus=kind, bonus_beta=beta)
                .scores(start[None], [np.random.default_rng(9)])[0] for beta in betas]
        # same draws, same (greedy) later actions: the scores are linear in beta, with a positive slope
        slope = (runs[-1] - runs[0]) / betas[-1]
        for beta, run in zip(betas, runs, strict=True):
            np.testing.assert_allclose(run, runs[0] + beta * slope, rtol=1e-9, atol=1e-9)
        assert np.all(slope > 0)
        gain[name] = slope
    assert gain["near"].mean() > gain["far"].mean()


def test_evaluate_reports_the_true_return(lake_models, lake_q):
    model = lake_models["st"]
    loud = LookaheadPolicy(model, lake_q, depth=2, n_rollouts=1, domain=LAKE, bonus="count", bonus_beta=1000.0)
    start = LAKE.sample_initial(0, (1,))
    assert loud.scores(start, [np.random.default_rng(0)]).min() > 100  # the bonus drives the rollouts...
    result = evaluate(loud, n_episodes=2, max_steps=4, random_state=0, domain=LAKE)
    # ...the returns are the true rewards' (at most one goal or shore reward per episode)
    assert np.all(np.abs(result["returns"]) <= max(abs(LAKE.params.goal_reward), abs(LAKE.params.shore_reward)))
    off = LookaheadPolicy(model, lake_q, depth=2, n_rollouts=1, domain=LAKE, bonus="count", bonus_beta=0.0)
    plain = LookaheadPolicy(model, lake_q, depth=2, n_rollouts=1, domain=LAKE)
    np.testing.assert_array_equal(evaluate(off, n_episodes=2, max_steps=4, random_state=0, domain=LAKE)["returns"],
                                  evaluate(plain, n_episodes=2, max_steps=4, random_state=0, domain=LAKE)["returns"])


def test_policy_validation(lake_models, lake_q):
    model = lake_models["st"]
    for bad in ("ucb", "Count", 1, True):
        with pytest.raises(ValueError, match="bonus must be one of None, 'count', 'variance'"):
            LookaheadPolicy(model, lake_q, domain=LAKE, bonus=bad, bonus_beta=1.0)
    # a bonus without its weight takes the domain's (its scale is the domain's rewards); without a bonus the
    # weight is 0, and a weight without a bonus is refused
    for kind in ("count", "variance"):
        assert LookaheadPolicy(model, lake_q, domain=LAKE, bonus=kind).bonus_beta == LAKE.bonus_weights[kind]
    assert dict(LAKE.bonus_weights) == {"count": 0.1, "variance": 0.02}
    assert LookaheadPolicy(model, lake_q, domain=LAKE).bonus_beta == 0.0
    with pytest.raises(ValueError, match="bonus_beta must be None or 0 without a bonus, got 5"):
        LookaheadPolicy(model, lake_q, domain=LAKE, bonus_beta=5.0)
    for bad, message in ((-0.1, "bonus_beta must be >= 0"), (np.inf, "bonus_beta must be finite"),
                         (np.nan, "bonus_beta must be finite")):
        with pytest.raises(ValueError, match=message):
            LookaheadPolicy(model, lake_q, domain=LAKE, bonus="count", bonus_beta=bad)
    with pytest.raises(TypeError, match="bonus_beta must be a real number"):
        LookaheadPolicy(model, lake_q, domain=LAKE, bonus="count", bonus_beta="1")
    # a model without uncertainty (the simulator: the True-Model) refuses a bonus that is on...
    with pytest.raises(ValueError, match="bonus='variance' needs a model with uncertainty"):
        LookaheadPolicy(LAKE, lake_q, domain=LAKE, bonus="variance", bonus_beta=1.0)
    # ...and takes one that is off
    assert LookaheadPolicy(LAKE, lake_q, domain=LAKE, bonus="count", bonus_beta=0.0).bonus == "count"
    policy = LookaheadPolicy(model, lake_q, domain=LAKE, bonus="variance", bonus_beta=0.5)
    assert "bonus='variance', bonus_beta=0.5" in repr(policy)
    assert "bonus" not in repr(LookaheadPolicy(model, lake_q, domain=LAKE, bonus="variance", bonus_beta=0.0))
