"""The Gymnasium environments: API, seeding, episode ends, vector = N singles."""

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import SyncVectorEnv

import mtfactors  # noqa: F401  (registers the environment)
from mtfactors.envs.gym_env import LakeCrossingEnv, LakeCrossingVectorEnv
from mtfactors.envs.lake import LakeParams

ENV_ID = "mtfactors/LakeCrossing-v0"


def spread_state():
    state = np.zeros((41, 5))
    grid = np.stack(np.meshgrid(np.arange(7), np.arange(7)), -1).reshape(-1, 2)[:41]
    state[:, :2] = 20.0 + 20.0 * grid
    return state


def rollout(env, seed, n_steps, action_seed=0):
    rng = np.random.default_rng(action_seed)
    observation, info = env.reset(seed=seed)
    trace = [observation]
    for _ in range(n_steps):
        observation, reward, terminated, truncated, info = env.step(int(rng.integers(5)))
        trace.append(observation)
        if terminated or truncated:
            break
    return np.array(trace)


@pytest.mark.parametrize("params", [None, LakeParams(object_shore="reflect"), LakeParams(noise_std=0.0)])
def test_check_env_passes_without_warnings(params):
    env = gym.make(ENV_ID, params=params, render_mode="rgb_array").unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env)


def test_make_after_import():
    env = gym.make(ENV_ID, render_mode="rgb_array")
    assert env.observation_space.shape == (41, 5) and env.observation_space.dtype == np.float64
    assert env.action_space == gym.spaces.Discrete(5)
    observation, info = env.reset(seed=0)
    assert observation.shape == (41, 5) and env.observation_space.contains(observation)
    assert info["object_types"].tolist() == [0] + [1] * 10 + [2] * 10 + [3] * 10 + [4] * 10
    np.testing.assert_array_equal(observation[0], (20.0, 5.0, 0.0, 0.5, 0.0))
    observation, reward, terminated, truncated, info = env.step(2)
    assert isinstance(reward, float) and isinstance(terminated, bool) and isinstance(truncated, bool)
    assert "object_types" in info
    frame = env.render()
    assert frame.shape == (400, 400, 3) and frame.dtype == np.uint8
    custom = gym.make(ENV_ID, params={"max_steps": 7})
    assert custom.unwrapped.domain.max_steps == 7


def test_seeding_the_gymnasium_way():
    env = LakeCrossingEnv()
    a = rollout(env, 3, 40)
    b = rollout(LakeCrossingEnv(), 3, 40)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(rollout(env, 4, 40)[:2], a[:2])
    # reset without a seed continues the generator instead of repeating
    env.reset(seed=3)
    first, _ = env.reset()
    second, _ = env.reset()
    assert not np.array_equal(first, second)
    # only env.np_random is used: numpy's global generator is untouched
    np.random.seed(0)
    expected = np.random.random()
    np.random.seed(0)
    rollout(LakeCrossingEnv(), 1, 10)
    assert np.random.random() == expected


def test_truncation_at_max_steps():
    env = LakeCrossingEnv(params=LakeParams(max_steps=5, noise_std=0.0))
    state = spread_state()
    state[0] = (100.0, 100.0, 0.0, 0.0, 0.0)  # at rest in the middle: never terminates
    env.reset(seed=0, options={"state": state})
    flags = [env.step(0)[2:4] for _ in range(5)]
    assert flags == [(False, False)] * 4 + [(False, True)]
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(0)


@pytest.mark.parametrize("boat, reward", [((150.0, 180.0, 0.0, 5.0, 0.0), 10.0), ((100.0, 2.0, 0.0, -4.0, 0.0), -1.0)])
def test_goal_and_shore_terminate(boat, reward):
    env = LakeCrossingEnv(params=LakeParams(noise_std=0.0))
    state = spread_state()
    state[0] = boat
    env.reset(seed=0, options={"state": state})
    _, got, terminated, truncated, _ = env.step(2)
    assert (got, terminated, truncated) == (reward, True, False)


def test_episode_lengths_of_the_random_policy_are_bounded():
    env = LakeCrossingEnv()
    for seed in range(3):
        trace = rollout(env, seed, 500)
        assert 2 <= len(trace) <= 201
        assert all(env.observation_space.contains(o) for o in trace)


@pytest.mark.parametrize("action", [5, -1, 1.5, "left", np.array([1, 2]), True, None])
def test_bad_actions(action):
    env = LakeCrossingEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action must be"):
        env.step(action)


def test_bad_use():
    with pytest.raises(RuntimeError, match="reset"):
        LakeCrossingEnv().step(0)
    with pytest.raises(RuntimeError, match="reset"):
        LakeCrossingEnv(render_mode="rgb_array").render()
    with pytest.raises(ValueError, match="render_mode"):
        LakeCrossingEnv(render_mode="human")
    with pytest.raises(TypeError, match="params must be"):
        LakeCrossingEnv(params=3)
    env = LakeCrossingEnv()
    with pytest.raises(ValueError, match=r"options\['state'\] must have shape"):
        env.reset(options={"state": np.zeros((40, 5))})
    with pytest.raises(ValueError, match=r"options\['state'\] must be finite"):
        env.reset(options={"state": np.full((41, 5), np.nan)})
    outside = spread_state()
    outside[3, 0] = 250.0
    with pytest.raises(ValueError, match=r"entry \[3, 0\] is 250"):
        env.reset(options={"state": outside})
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"low": 0})
    with pytest.raises(TypeError, match="options must be a dict"):
        env.reset(options=[1])
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render mode"):
        assert env.render() is None


# ------------------------------------------------------------- vector env
def assert_same_step(a, b):
    for x, y in zip(a[:4], b[:4], strict=True):
        np.testing.assert_array_equal(x, y)
    assert a[4].keys() == b[4].keys()
    for key in a[4]:
        np.testing.assert_array_equal(a[4][key], b[4][key])


@pytest.mark.parametrize("params", [LakeParams(max_steps=25), LakeParams(max_steps=25, object_shore="reflect")])
def test_vector_env_equals_n_single_envs(params):
    n = 6
    vector = LakeCrossingVectorEnv(n, params=params)
    sync = SyncVectorEnv([lambda: LakeCrossingEnv(params=params) for _ in range(n)])
    assert vector.metadata["autoreset_mode"] == sync.metadata["autoreset_mode"]
    rng = np.random.default_rng(0)
    reset_v, reset_s = vector.reset(seed=11), sync.reset(seed=11)
    np.testing.assert_array_equal(reset_v[0], reset_s[0])
    ends = 0
    for _ in range(70):  # several episodes each: truncations, shores and autoresets
        actions = rng.integers(0, 5, size=n)
        step_v, step_s = vector.step(actions), sync.step(actions)
        assert_same_step(step_v, step_s)
        ends += int(np.sum(step_v[2] | step_v[3]))
    assert ends >= n * 2
    # a new reset with a list of seeds, then a partial reset
    seeds = [5, None, 7, 8, None, 1]
    np.testing.assert_array_equal(vector.reset(seed=seeds)[0], sync.reset(seed=seeds)[0])
    mask = np.array([True, False, True, False, False, False])
    out_v = vector.reset(options={"reset_mask": mask.copy()})
    out_s = sync.reset(options={"reset_mask": mask.copy()})
    np.testing.assert_array_equal(out_v[0], out_s[0])
    for key in out_s[1]:
        np.testing.assert_array_equal(out_v[1][key], out_s[1][key])
    for _ in range(5):
        actions = rng.integers(0, 5, size=n)
        assert_same_step(vector.step(actions), sync.step(actions))


def test_make_vec_vector_entry_point():
    envs = gym.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point", render_mode="rgb_array")
    assert isinstance(envs.unwrapped, LakeCrossingVectorEnv)
    observations, infos = envs.reset(seed=0)
    assert observations.shape == (3, 41, 5) and infos["object_types"].shape == (3, 41)
    single = LakeCrossingEnv()
    for i in range(3):
        np.testing.assert_array_equal(observations[i], single.reset(seed=i)[0])
    observations, rewards, terminated, truncated, _ = envs.step(np.array([0, 1, 2]))
    assert rewards.shape == terminated.shape == truncated.shape == (3,)
    frames = envs.render()
    assert len(frames) == 3 and frames[0].shape == (400, 400, 3)
    envs.close()


def test_vector_env_bad_use():
    envs = LakeCrossingVectorEnv(2)
    with pytest.raises(RuntimeError, match="reset"):
        envs.step(np.array([0, 0]))
    envs.reset(seed=0)
    with pytest.raises(ValueError, match="actions must be 2 integers"):
        envs.step(np.array([0, 0, 0]))
    with pytest.raises(ValueError, match="actions must be 2 integers"):
        envs.step(np.array([0.5, 1.0]))
    with pytest.raises(ValueError, match=r"actions must be in \[0, 4\]"):
        envs.step(np.array([0, 7]))
    with pytest.raises(ValueError, match="seed must be"):
        envs.reset(seed=[1, 2, 3])
    with pytest.raises(ValueError, match="reset_mask"):
        envs.reset(options={"reset_mask": np.array([False, False])})
    with pytest.raises((TypeError, ValueError), match="num_envs"):
        LakeCrossingVectorEnv(0)


def test_observation_bounds_cover_the_terminal_step():
    env = LakeCrossingEnv()
    high = env.observation_space.high
    assert high[0, 0] == pytest.approx(200 + 5 + 20 * 0.05)
    assert np.all(env.observation_space.high[:, 4] == pytest.approx(math.pi / 6))
    reflect = LakeCrossingEnv(params=LakeParams(object_shore="reflect"))
    assert reflect.observation_space.high[1, 0] == 200.0
