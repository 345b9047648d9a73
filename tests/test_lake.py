"""The lake simulator against the paper's equations (Sec. 5.1, Table 1)."""

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mtfactors.envs import BeadsOnAWire
from mtfactors.envs.lake import DEFAULT_RHO, LakeCrossing, LakeParams

PAPER = LakeCrossing()
QUIET = LakeCrossing(LakeParams(noise_std=0.0))


def rotate(velocity, nu):
    db, dd = velocity
    return np.array([db * math.cos(nu) - dd * math.sin(nu), db * math.sin(nu) + dd * math.cos(nu)])


def spread_state(lake=PAPER):
    """Every factor alone: on a grid with spacing 20 (> radius), at rest."""
    state = np.zeros((lake.n_factors, 5))
    grid = np.stack(np.meshgrid(np.arange(7), np.arange(7)), -1).reshape(-1, 2)[: lake.n_factors]
    state[:, :2] = 20.0 + 20.0 * grid
    return state


def dense_states(rng, n, lake=PAPER, width=15.0):
    """Uniform states squeezed into a small square: many interactions."""
    states = lake.sample_uniform(rng, (n,))
    states[..., :2] = 50.0 + rng.uniform(0, width, states[..., :2].shape)
    return states


# ------------------------------------------------------------------ params
def test_paper_constants():
    p = LakeParams()
    assert p.inertia == (0.05, 0.01, 0.04, 0.3, 0.6)
    assert p.goal == (150.0, 200.0) and p.goal_radius == 15.0
    assert p.goal_reward == 10.0 and p.shore_reward == -1.0
    assert p.boat_start == (20.0, 5.0, 0.0, 0.5, 0.0)
    assert p.gamma == 0.98 and p.max_steps == 200 and p.radius == 5.0
    assert p.actions == ((0.0, 0.0), (2.0, 0.0), (5.0, 0.0), (1.0, -math.pi / 6), (1.0, math.pi / 6))
    assert PAPER.n_factors == 41
    # rho: the calibrated default strength between different types, 1 within
    np.testing.assert_array_equal(np.asarray(p.rho), np.where(np.eye(5, dtype=bool), 1.0, DEFAULT_RHO))
    assert LakeParams(rho=0.3).rho == LakeParams(rho=np.where(np.eye(5, dtype=bool), 1.0, 0.3)).rho
    assert np.asarray(LakeParams(n_objects_per_type=(1, 2), rho=0.5, inertia=(1, 1, 1)).rho).shape == (3, 3)
    assert PAPER.object_types.tolist() == [0] + [1] * 10 + [2] * 10 + [3] * 10 + [4] * 10


def test_params_round_trip_through_json():
    p = LakeParams(noise_std=(0.1, 0.2, 0.3, 0.4, 0.05), max_steps=17,
                   rho=[[1, 0.5, 1, 1, 1], [0.2, 1, 1, 1, 1], [1] * 5, [1] * 5, [1] * 5])
    assert LakeParams.from_dict(json.loads(json.dumps(p.to_dict()))) == p
    lake = LakeCrossing.from_config(json.loads(json.dumps(LakeCrossing(p).to_config())))
    assert lake.params == p


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"inertia": (0.05, 0.01, 0.04, 0.3)}, "inertia must have 5 entries"),
        ({"inertia": (0.05, 0.01, 0.04, 0.3, -0.6)}, "inertia must be > 0"),
        ({"inertia": (0.05, 0.01, float("nan"), 0.3, 0.6)}, "inertia must be finite"),
        ({"rho": np.full((4, 4), 1.0)}, r"rho must be a number or have shape \(5, 5\)"),
        ({"rho": 1.5}, r"rho must lie in \[0, 1\]"),
        ({"rho": -0.1}, r"rho must lie in \[0, 1\]"),
        ({"rho": "strong"}, "rho must be a number or a matrix of numbers"),
        ({"rho": "0.5"}, "rho must be a number or a matrix of numbers"),
        ({"rho": True}, "rho must be a number or a matrix of numbers"),
        ({"rho": np.full((5, 5), 0.5)}, "ones on the diagonal"),
        ({"rho": np.full((5, 5), 2.0)}, r"rho must lie in \[0, 1\]"),
        ({"noise_std": -0.1}, "noise_std must be >= 0"),
        ({"noise_std": (0.1, 0.1)}, "noise_std"),
        ({"radius": 0.0}, "radius must be > 0"),
        ({"max_neighbours": -1}, "max_neighbours must be >= 0"),
        ({"max_steps": 0}, "max_steps must be >= 1"),
        ({"gamma": 1.0}, r"gamma must be in \[0, 1\)"),
        ({"object_shore": "wrap"}, "object_shore must be one of"),
        ({"n_objects_per_type": (10, -1)}, "n_objects_per_type"),
        ({"actions": ((0, 0, 0),)}, r"actions must have shape \(n_actions, 2\)"),
        ({"boat_start": (1, 2)}, "boat_start must have 5 entries"),
        ({"goal": "far"}, "goal must be numbers"),
    ],
)
def test_bad_params_are_rejected(kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        LakeParams(**kwargs)


def test_bad_configs_are_rejected():
    with pytest.raises(ValueError, match="unknown LakeParams fields"):
        LakeParams.from_dict({"noise": 0.1})
    with pytest.raises(TypeError, match="expects a dict"):
        LakeParams.from_dict([1, 2])
    with pytest.raises(ValueError, match="not a lake domain config"):
        LakeCrossing.from_config({"domain": "pond"})
    with pytest.raises(TypeError, match="params must be a LakeParams"):
        LakeCrossing({"noise_std": 0.0})


# -------------------------------------------------------------- dynamics
def test_object_alone_turns_its_velocity_by_its_rotation_speed():
    state = spread_state()
    state[7, 2:] = (3.0, -1.0, 0.3)
    state[0, 2:] = (0.0, 0.0, 0.0)
    out = PAPER.expected_next(state, 0)
    np.testing.assert_allclose(out[7, :2], state[7, :2] + (3.0, -1.0), rtol=0, atol=1e-12)
    np.testing.assert_allclose(out[7, 2:4], rotate((3.0, -1.0), 0.3), rtol=0, atol=1e-12)
    assert out[7, 4] == 0.3
    # every other (resting) factor stays where it is
    rest = np.delete(np.arange(41), 7)
    np.testing.assert_array_equal(out[rest], state[rest])


def test_two_interacting_objects_mix_rotated_velocities_by_inertia():
    state = spread_state()
    f, g = 3, 35  # type 1 (inertia 0.01) and type 4 (inertia 0.6)
    state[g, :2] = state[f, :2] + (3.0, 0.0)
    state[f, 2:] = (1.0, 2.0, 0.2)
    state[g, 2:] = (-2.0, 0.5, -0.4)
    out = PAPER.expected_next(state, 0)
    rho = PAPER.params.rho
    for a, b in ((f, g), (g, f)):
        t_a, t_b = PAPER.object_types[a], PAPER.object_types[b]
        w_a = rho[t_a][t_a] * PAPER.params.inertia[t_a]
        w_b = rho[t_a][t_b] * PAPER.params.inertia[t_b]
        expected = (w_a * rotate(state[a, 2:4], state[a, 4]) + w_b * rotate(state[b, 2:4], state[b, 4])) / (w_a + w_b)
        np.testing.assert_allclose(out[a, 2:4], expected, rtol=0, atol=1e-12)
        np.testing.assert_allclose(out[a, :2], state[a, :2] + state[a, 2:4], rtol=0, atol=1e-12)
        assert out[a, 4] == state[a, 4]


def test_weights_are_rho_times_inertia_and_sum_to_one():
    rho = np.ones((5, 5))
    rho[1, 4] = 0.25  # how much a type-4 object moves a type-1 object
    rho[1, 2] = 0.5
    lake = LakeCrossing(LakeParams(rho=rho, noise_std=0.0))
    state = spread_state(lake)
    f, g, h = 1, 15, 38  # types 1, 2, 4
    state[g, :2] = state[f, :2] + (0.0, 2.0)
    state[h, :2] = state[f, :2] + (0.0, -3.0)
    # (a) identical rotated velocities: a convex mixture returns them exactly
    for k in (f, g, h):
        state[k, 2:] = (2.0, 1.0, 0.0)
    out = lake.expected_next(state, 0)
    np.testing.assert_allclose(out[f, 2:4], (2.0, 1.0), rtol=0, atol=1e-12)
    # (b) distinct velocities: weights rho[1, t] * I_t / Z
    velocities = {f: (1.0, 0.0, 0.1), g: (0.0, 3.0, -0.2), h: (-4.0, 1.0, 0.5)}
    for k, v in velocities.items():
        state[k, 2:] = v
    out = lake.expected_next(state, 0)
    weights = np.array([1.0 * 0.01, 0.5 * 0.04, 0.25 * 0.6])
    weights /= weights.sum()
    expected = sum(w * rotate(velocities[k][:2], velocities[k][2]) for w, k in zip(weights, (f, g, h), strict=True))
    np.testing.assert_allclose(out[f, 2:4], expected, rtol=0, atol=1e-12)
    assert lake.dependency(state)[f].tolist() == [f, g, h]  # g is nearer (2 < 3)
    # the heavy object only feels the light ones through rho[4, .] = 1
    w4 = np.array([0.6, 0.01])  # h itself, then f at distance 3 (g is 5 away: not within the radius)
    expected_h = (w4[0] * rotate(velocities[h][:2], velocities[h][2])
                  + w4[1] * rotate(velocities[f][:2], velocities[f][2])) / w4.sum()
    np.testing.assert_allclose(out[h, 2:4], expected_h, rtol=0, atol=1e-12)


def test_only_the_two_nearest_neighbours_act():
    state = spread_state()
    f = 12
    offsets = {20: (1.0, 0.0), 30: (0.0, 2.0), 40: (-3.0, 0.0), 5: (0.0, -4.0)}
    for k, offset in offsets.items():
        state[k, :2] = state[f, :2] + offset
        state[k, 2:] = (1.0 + k / 10, -1.0, 0.1)
    assert PAPER.dependency(state)[f].tolist() == [f, 20, 30]
    out = PAPER.expected_next(state, 0)
    t = PAPER.object_types
    inertia = np.asarray(PAPER.params.inertia)
    members = [f, 20, 30]
    w = np.asarray(PAPER.params.rho)[t[f], t[members]] * inertia[t[members]]
    w /= w.sum()
    expected = sum(wi * rotate(state[k, 2:4], state[k, 4]) for wi, k in zip(w, members, strict=True))
    np.testing.assert_allclose(out[f, 2:4], expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("action", range(5))
def test_boat_action_term(action):
    state = spread_state()
    state[0, 2:] = (3.0, 4.0, 0.1)  # speed v = 5 = v_max
    a1, a2 = PAPER.action_table[action]
    out = PAPER.expected_next(state, action)
    v = 5.0
    expected_velocity = rotate((3.0, 4.0), 0.1) + (a1 - v) * 0.05 * np.array([3.0, 4.0]) / v
    np.testing.assert_allclose(out[0, 2:4], expected_velocity, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out[0, 4], 0.1 + (a2 - 0.1) * v / 5.0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out[0, :2], state[0, :2] + (3.0, 4.0), rtol=0, atol=1e-12)


def test_boat_at_speed_zero_gets_no_push_and_keeps_its_rotation():
    state = spread_state()
    state[0, 2:] = (0.0, 0.0, 0.2)
    out = PAPER.expected_next(state, 2)
    np.testing.assert_array_equal(out[0], state[0])


def test_action_term_is_the_boats_only():
    state = spread_state()
    state[:, 2:] = (1.0, 1.0, 0.0)
    outs = [PAPER.expected_next(state, a) for a in range(5)]
    for out in outs[1:]:
        np.testing.assert_array_equal(out[1:], outs[0][1:])
        assert not np.array_equal(out[0], outs[0][0])


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), max_neighbours=st.integers(0, 3), dense=st.booleans(),
       object_shore=st.sampled_from(["none", "reflect"]))
def test_kernel_equals_numpy_reference(seed, max_neighbours, dense, object_shore):
    rng = np.random.default_rng(seed)
    rho = np.eye(5) + (1 - np.eye(5)) * rng.uniform(0, 1, (5, 5))
    lake = LakeCrossing(LakeParams(rho=rho, max_neighbours=max_neighbours, object_shore=object_shore))
    states = dense_states(rng, 16, lake) if dense else lake.sample_uniform(rng, (16,))
    actions = lake.sample_actions(rng, (16,))
    noise = rng.standard_normal(states.shape) * 20  # large: exercise clipping and the shore
    np.testing.assert_allclose(lake._transition(states, actions, noise),
                               lake.transition_with_noise_reference(states, actions, noise), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(lake.expected_next(states, actions),
                               lake._expected_next_reference(states, actions, lake.dependency(states)), rtol=1e-12,
                               atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_positions_advance_by_velocity_and_rotation_is_kept(seed):
    rng = np.random.default_rng(seed)
    states = dense_states(rng, 4)
    actions = PAPER.sample_actions(rng, (4,))
    out = PAPER.expected_next(states, actions)
    np.testing.assert_allclose(out[..., :2], states[..., :2] + states[..., 2:4], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(out[..., 1:, 4], states[..., 1:, 4])
    # a convex mixture of rotations: no object speeds up beyond its fastest neighbour
    speed = np.hypot(states[..., 2], states[..., 3])
    dep = PAPER.dependency(states)
    neighbour_speed = np.take_along_axis(speed, np.where(dep >= 0, dep, 0).reshape(4, -1), 1).reshape(dep.shape)
    fastest = np.where(dep >= 0, neighbour_speed, 0).max(-1)
    assert np.all(np.hypot(out[..., 1:, 2], out[..., 1:, 3]) <= fastest[..., 1:] + 1e-9)


def test_any_batch_shape():
    rng = np.random.default_rng(0)
    states = PAPER.sample_uniform(rng, (2, 3))
    actions = PAPER.sample_actions(rng, (2, 3))
    assert PAPER.step(states, actions, 0).shape == (2, 3, 41, 5)
    assert PAPER.dependency(states).shape == (2, 3, 41, 3)
    assert PAPER.reward(states, actions, states).shape == (2, 3)
    flat = PAPER.step(states.reshape(6, 41, 5), actions.reshape(6), 0)
    np.testing.assert_array_equal(PAPER.step(states, actions, 0).reshape(6, 41, 5), flat)
    single = PAPER.expected_next(states[1, 2], actions[1, 2])
    np.testing.assert_array_equal(single, PAPER.expected_next(states, actions)[1, 2])


@pytest.mark.parametrize("domain", [PAPER, BeadsOnAWire()], ids=["lake", "beads"])
def test_both_domains_read_a_batch_shape_alike(domain):
    rng = np.random.default_rng(0)
    assert domain.sample_actions(rng, 3).shape == domain.sample_actions(rng, (3,)).shape == (3,)
    assert domain.sample_uniform(rng, np.int64(2)).shape[0] == 2
    for bad, error in ((True, TypeError), ((2.5,), TypeError), ("3", TypeError), ((-1,), ValueError)):
        with pytest.raises(error, match="batch_shape must be"):
            domain.sample_actions(rng, bad)


# ---------------------------------------------------------------- step
def test_objects_float_past_the_shore_by_default():
    state = spread_state(QUIET)
    state[4, :] = (1.0, 100.0, -3.0, 0.0, 0.0)
    state[25, :] = (100.0, 198.0, 0.0, 4.0, 0.0)
    assert QUIET.params.object_shore == "none"
    out = QUIET.step(state, 1, 0)
    np.testing.assert_array_equal(out[[4, 25]], QUIET.expected_next(state, 1)[[4, 25]])
    assert out[4, 0] == -2.0 and out[25, 1] == 202.0


def test_step_without_noise_is_expected_next_plus_clipping_and_shore():
    QUIET = LakeCrossing(LakeParams(noise_std=0.0, object_shore="reflect"))
    state = spread_state(QUIET)
    state[4, :] = (1.0, 100.0, -3.0, 0.0, 0.0)     # object crosses b = 0: bounces
    state[25, :] = (100.0, 198.0, 0.0, 4.0, 0.0)   # object crosses d = 200: bounces
    state[0, :] = (1.0, 60.0, -3.0, 0.0, 0.0)      # boat crosses b = 0: does not bounce
    state[16, 2:] = (5.0, 5.0, math.pi / 6)
    out = QUIET.step(state, 1, 0)
    np.testing.assert_allclose(out[4], (2.0, 100.0, 3.0, 0.0, 0.0), atol=1e-12)
    np.testing.assert_allclose(out[25], (100.0, 198.0, 0.0, -4.0, 0.0), atol=1e-12)
    assert out[0, 0] == pytest.approx(-2.0) and out[0, 2] < 0
    # rotated (5, 5) has |component| > 5: clipped to the state space
    assert np.all(np.abs(out[:, 2:4]) <= 5.0) and out[16, 3] == 5.0
    expected = QUIET.expected_next(state, 1)
    untouched = np.setdiff1d(np.arange(41), [0, 4, 16, 25])
    np.testing.assert_array_equal(out[untouched], expected[untouched])


def test_transition_checks_the_noise_shape():
    states = PAPER.sample_uniform(0, (3,))
    with pytest.raises(ValueError, match="noise must have the shape of states"):
        PAPER._transition(states, np.zeros(3, int), np.zeros((3, 5, 41)))


def test_rotation_speed_is_clipped():
    state = spread_state(QUIET)
    state[0, 2:] = (0.0, 5.0, 0.5)
    lake = LakeCrossing(LakeParams(noise_std=(0, 0, 0, 0, 1.0)))
    out = lake._transition(state, np.array(4), np.full(state.shape, 10.0))
    assert np.all(np.abs(out[:, 4]) <= math.pi / 6)
    assert out[0, 4] == pytest.approx(math.pi / 6)


def test_noise_has_the_configured_scale():
    rng = np.random.default_rng(1)
    states = PAPER.sample_uniform(rng, (4000,))
    states[..., :2] = 100.0 + 3 * states[..., :2] / 200  # bunched (many interactions), far from the shore
    states[..., 2:] *= 0.5  # far from the clipping bounds
    actions = PAPER.sample_actions(rng, (4000,))
    residual = PAPER.step(states, actions, 2) - PAPER.expected_next(states, actions)
    objects = residual[:, 1:].reshape(-1, 5)  # the boat's rotation can end near its bound: left out
    np.testing.assert_allclose(objects.std(0), PAPER.params.noise_std, rtol=0.03)
    np.testing.assert_allclose(objects.mean(0), 0.0, atol=0.002)


def test_same_seed_same_step_different_seed_different():
    rng = np.random.default_rng(5)
    states = PAPER.sample_uniform(rng, (50,))
    actions = PAPER.sample_actions(rng, (50,))
    np.testing.assert_array_equal(PAPER.step(states, actions, 7), PAPER.step(states, actions, 7))
    np.testing.assert_array_equal(PAPER.step(states, actions, np.random.default_rng(7)), PAPER.step(states, actions, 7))
    assert not np.array_equal(PAPER.step(states, actions, 7), PAPER.step(states, actions, 8))
    assert not np.array_equal(PAPER.sample_uniform(1, (3,)), PAPER.sample_uniform(2, (3,)))
    np.testing.assert_array_equal(PAPER.sample_initial(1, (3,)), PAPER.sample_initial(1, (3,)))


def test_agent_alone_is_the_boat_in_an_empty_lake():
    state = spread_state(QUIET)
    state[0, 2:] = (1.0, 2.0, -0.2)
    for action in range(5):
        alone = QUIET.sample_agent_alone(state[0], action, 0)
        np.testing.assert_allclose(alone, QUIET.step(state, action, 0)[0], rtol=0, atol=1e-12)
    rng = np.random.default_rng(0)
    boats = PAPER.sample_uniform(rng, (100,))[:, 0]
    assert PAPER.sample_agent_alone(boats, np.zeros(100, int), 3).shape == (100, 5)


# ------------------------------------------------------- reward and end
@pytest.mark.parametrize(
    "boat, reward, terminal",
    [
        ((150.0, 190.0), 10.0, True),     # inside the goal disc
        ((150.0, 185.0), 10.0, True),     # on its edge: distance 15
        ((160.0, 201.0), 10.0, True),     # past the shore but within 15 of the goal: the goal wins
        ((150.0, 184.9), 0.0, False),
        ((100.0, 201.0), -1.0, True),     # upper shore
        ((-0.1, 50.0), -1.0, True),
        ((200.1, 50.0), -1.0, True),
        ((50.0, -0.1), -1.0, True),
        ((0.0, 0.0), 0.0, False),         # on the boundary: still in the lake
        ((100.0, 100.0), 0.0, False),
    ],
)
def test_goal_and_shore(boat, reward, terminal):
    state = spread_state()
    state[0, :2] = boat
    assert PAPER.reward(state, 0, state) == reward
    assert PAPER.terminal(state) == terminal
    assert PAPER.at_goal(state) == (reward == 10.0)
    assert PAPER.agent_reward(state[0]) == reward
    assert PAPER.agent_terminal(state[0]) == terminal


def test_objects_do_not_end_the_episode():
    state = spread_state()
    state[0, :2] = (100.0, 100.0)
    state[1:, :2] = 0.0
    assert not PAPER.terminal(state) and PAPER.reward(state, 0, state) == 0.0


# ----------------------------------------------------------- dependency
def test_dependency_order_cap_padding_and_ties():
    state = spread_state()
    base = state[10, :2].copy()
    state[3, :2] = base + (4.0, 0.0)
    state[2, :2] = base + (0.0, 1.0)
    state[9, :2] = base + (0.0, -4.0)   # ties with 3 at distance 4: the lower index first
    state[11, :2] = base + (5.0, 0.0)   # exactly the radius: not within (strict <, eq. 5)
    dep = PAPER.dependency(state)
    assert dep[10].tolist() == [10, 2, 3]   # nearest first, cap at two (9 is dropped)
    assert dep[0].tolist() == [0, -1, -1]   # alone: padded with -1
    assert dep[2].tolist() == [2, 10, 3]    # 3 is sqrt(17) away, 9 is 5 away: not within
    assert dep[11].tolist() == [11, 3, -1]
    assert dep.dtype == np.int64
    lake = LakeCrossing(LakeParams(max_neighbours=3))
    assert lake.dependency(state)[10].tolist() == [10, 2, 3, 9]


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_dependency_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    states = dense_states(rng, 3, width=25.0)
    dep = PAPER.dependency(states)
    for s in range(3):
        pos = states[s, :, :2]
        dist = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
        np.fill_diagonal(dist, np.inf)
        for f in range(41):
            near = [g for g in np.lexsort((np.arange(41), dist[f])) if dist[f, g] < 5][:2]
            assert dep[s, f].tolist() == [f] + near + [-1] * (2 - len(near))


# ------------------------------------------------------------- samplers
def test_samplers():
    initial = PAPER.sample_initial(0, (200,))
    assert initial.shape == (200, 41, 5)
    np.testing.assert_array_equal(initial[:, 0], np.tile(PAPER.params.boat_start, (200, 1)))
    uniform = PAPER.sample_uniform(0, 500)
    assert np.all(uniform >= PAPER.state_low) and np.all(uniform <= PAPER.state_high)
    assert uniform[..., 0].max() > 190 and uniform[..., 2].min() < -4.5  # covers the whole space
    actions = PAPER.sample_actions(0, (1000,))
    assert set(np.unique(actions)) == set(range(5))


# ------------------------------------------------------------ bad input
@pytest.mark.parametrize(
    "call, error, match",
    [
        (lambda s, a: PAPER.step(s[:, :40], a, 0), ValueError, r"states must have shape \(\.\.\., 41, 5\)"),
        (lambda s, a: PAPER.step(s[..., :4], a, 0), ValueError, "states must have shape"),
        (lambda s, a: PAPER.step(np.where(s > 100, np.nan, s), a, 0), ValueError, "states must be finite"),
        (lambda s, a: PAPER.step(s, a + 5, 0), ValueError, r"actions must be in \[0, 4\]"),
        (lambda s, a: PAPER.step(s, -a - 1, 0), ValueError, r"actions must be in \[0, 4\]"),
        (lambda s, a: PAPER.step(s, a[:2], 0), ValueError, r"actions must have shape \(3,\)"),
        (lambda s, a: PAPER.step(s, a + 0.5, 0), TypeError, "integer action indices"),
        (lambda s, a: PAPER.step(s, a.astype(str), 0), TypeError, "integer action indices"),
        (lambda s, a: PAPER.step(s, a, "seed"), TypeError, "rng must be"),
        (lambda s, a: PAPER.step(s, a, -3), ValueError, "rng must be a non-negative int"),
        (lambda s, a: PAPER.step("lake", a, 0), TypeError, "states must be an array of numbers"),
        (lambda s, a: PAPER.expected_next(s, a[:, None]), ValueError, "actions must have shape"),
        (lambda s, a: PAPER.expected_next(s, np.full(3, 9)), ValueError, "actions must be in"),
        (lambda s, a: PAPER.dependency(s[0, 0]), ValueError, "states must have shape"),
        (lambda s, a: PAPER.dependency(np.full_like(s, np.inf)), ValueError, "states must be finite"),
        (lambda s, a: PAPER.reward(s, a, s[:2]), ValueError, "next_states must have shape"),
        (lambda s, a: PAPER.reward(s, a, s * np.nan), ValueError, "next_states must be finite"),
        (lambda s, a: PAPER.terminal(s[..., :3]), ValueError, "next_states must have shape"),
        (lambda s, a: PAPER.at_goal(s[:, :5]), ValueError, "next_states must have shape"),
        (lambda s, a: PAPER.sample_agent_alone(s[:, 0, :4], a, 0), ValueError, "agent_states must have shape"),
        (lambda s, a: PAPER.sample_agent_alone(s[:, 0], a[:1], 0), ValueError, "actions must have shape"),
        (lambda s, a: PAPER.agent_reward(s[:, 0, :2]), ValueError, "next_agent_states must have shape"),
        (lambda s, a: PAPER.agent_terminal(np.full(5, np.nan)), ValueError, "must be finite"),
        (lambda s, a: PAPER.sample_uniform(0, (-1,)), ValueError, "batch_shape must be non-negative"),
        (lambda s, a: PAPER.sample_initial(0, "many"), (TypeError, ValueError), "batch_shape"),
        (lambda s, a: PAPER.sample_actions(0.5, 3), TypeError, "rng must be"),
    ],
)
def test_bad_input_gives_a_clear_error(call, error, match):
    states = PAPER.sample_uniform(0, (3,))
    actions = np.array([0, 1, 4])
    with pytest.raises(error, match=match):
        call(states, actions)


def test_transition_with_noise_is_step_with_the_same_draws():
    lake = LakeCrossing()
    rng = np.random.default_rng(3)
    states = lake.sample_uniform(rng, (4, 2))
    actions = rng.integers(0, lake.n_actions, (4, 2))
    noise = np.random.default_rng(7).standard_normal(states.shape)
    np.testing.assert_array_equal(lake.transition_with_noise(states, actions, noise),
                                  lake.step(states, actions, np.random.default_rng(7)))
    with pytest.raises(ValueError, match="noise must have the shape of states"):
        lake.transition_with_noise(states, actions, noise[:2])


@pytest.mark.parametrize("batch", [(), (3,), (2, 3)])
def test_step_unchecked_is_the_checked_methods_of_one_step(batch):
    lake = LakeCrossing(LakeParams(object_shore="reflect"))
    rng = np.random.default_rng(11)
    states = lake.sample_uniform(rng, batch)
    states[..., 0, :2] = rng.choice([1.0, 150.0, 199.0], batch + (2,))  # near the shore and the goal
    actions = np.asarray(lake.sample_actions(rng, batch))
    noise = rng.standard_normal(states.shape) * 5
    next_states, reward, terminal = lake.step_unchecked(states, actions, noise)
    np.testing.assert_array_equal(next_states, lake.transition_with_noise(states, actions, noise))
    np.testing.assert_array_equal(reward, lake.reward(states, actions, next_states))
    np.testing.assert_array_equal(terminal, lake.terminal(next_states))
    assert reward.shape == terminal.shape == batch and terminal.dtype == bool


def test_transition_with_noise_reference_checks_its_input_and_equals_the_kernel():
    lake = LakeCrossing()
    rng = np.random.default_rng(12)
    states = lake.sample_uniform(rng, (5,))
    actions = lake.sample_actions(rng, (5,))
    noise = rng.standard_normal(states.shape)
    np.testing.assert_allclose(lake.transition_with_noise_reference(states, actions, noise),
                               lake.transition_with_noise(states, actions, noise), rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="noise must have the shape of states"):
        lake.transition_with_noise_reference(states, actions, noise[:2])
    with pytest.raises(ValueError, match="actions must"):
        lake.transition_with_noise_reference(states, actions + 5, noise)
