"""Gymnasium environments of the lake crossing task (single and vectorised).

Both wrap the batched simulator :class:`mtfactors.envs.lake.LakeCrossing`: the
single environment steps a batch of one state, the vectorised one steps all
its sub-environments in one call of the same kernel, with each sub-environment
drawing its own noise from its own generator, so that ``N`` single
environments and one vector environment give the same rollouts under the same
seeds.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numpy.typing import ArrayLike

from .._validation import check_int, check_states
from .lake import LakeCrossing, LakeParams


def _make_domain(params):
    if params is None:
        params = LakeParams()
    elif isinstance(params, dict):
        params = LakeParams.from_dict(params)
    elif not isinstance(params, LakeParams):
        raise TypeError(f"params must be a LakeParams, a dict of its fields or None, got {type(params).__name__}")
    return LakeCrossing(params)


#: Position-noise standard deviations added to the position bounds.
NOISE_MARGIN = 20.0


def _observation_space(domain):
    """Box ``(n_factors, 5)`` of float64 with the state-space bounds of Sec. 5.1.

    Velocities and rotation speeds have the state-space bounds (the simulator
    clips them). Positions can leave ``[0, size]``, and get wider bounds:

    - the boat: the shore ends the episode only *after* the boat crossed it,
      so on the terminal step its ``(b, d)`` lies outside the lake by at most
      one step's displacement, ``max_speed`` plus the position noise;
    - the objects, with ``object_shore="none"`` (the default): they float on
      past the shore, at most ``max_steps`` displacements during an episode
      (with ``"reflect"`` they stay in ``[0, size]``).

    One displacement is bounded by ``max_speed + 20 * noise_std`` of that
    coordinate: exact without position noise, and exceeded with probability
    below ``1e-88`` per step with it (a 20-sigma Gaussian tail).
    """
    p = domain.params
    low = np.tile(domain.state_low, (domain.n_factors, 1))
    high = np.tile(domain.state_high, (domain.n_factors, 1))
    displacement = p.max_speed + NOISE_MARGIN * np.asarray(p.noise_std[:2])
    low[0, :2] -= displacement
    high[0, :2] += displacement
    if p.object_shore == "none":
        low[1:, :2] -= p.max_steps * displacement
        high[1:, :2] += p.max_steps * displacement
    return spaces.Box(low=low, high=high, dtype=np.float64)


def _check_render_mode(render_mode, modes):
    if render_mode is not None and render_mode not in modes:
        raise ValueError(f"render_mode must be None or one of {modes}, got {render_mode!r}")
    return render_mode


def _initial_state(domain, rng, options):
    """The episode's first state: ``options["state"]`` when given, else the
    paper's initial state (boat at ``boat_start``, objects uniform) from ``rng``."""
    if options is not None and not isinstance(options, dict):
        raise TypeError(f"options must be a dict or None, got {type(options).__name__}")
    if options and "state" in options:
        unknown = sorted(set(options) - {"state"})
        if unknown:
            raise ValueError(f"unknown reset options {unknown}; the only option is 'state'")
        state = check_states(options["state"], domain.n_factors, domain.factor_dim, "options['state']")
        if state.shape != (domain.n_factors, domain.factor_dim):
            raise ValueError(
                f"options['state'] must have shape {(domain.n_factors, domain.factor_dim)}, got {state.shape}"
            )
        outside = (state < domain.state_low) | (state > domain.state_high)
        if np.any(outside):
            f, k = np.argwhere(outside)[0]
            raise ValueError(
                f"options['state'] must lie in the state space {domain.state_low.tolist()} .. "
                f"{domain.state_high.tolist()}; entry [{f}, {k}] is {state[f, k]}"
            )
        return state.copy()
    if options:
        raise ValueError(f"unknown reset options {sorted(options)}; the only option is 'state'")
    return domain.sample_initial(rng)


class LakeCrossingEnv(gym.Env):
    """
    ## Description

    The lake crossing task of Simm, Hachiya and Sugiyama (2012), Sec. 5.1 and
    Table 1. A boat has to cross a 200 x 200 lake from its start near the
    lower shore to the goal on the upper shore, through 40 floating objects of
    4 types. Objects that come closer than 5 to each other interact: the next
    velocity of each is the weighted mean of the rotated velocities of itself
    and of its (at most two) nearest neighbours, weighted by their inertia. All
    constants are in :class:`mtfactors.envs.lake.LakeParams`; every choice the
    paper leaves open is explained in ``docs/lake.md``.

    ## Action Space

    `Discrete(5)`: an index into the action table `(a1, a2)` (target speed,
    target rotation speed):

    | Num | a1  | a2     | Meaning              |
    |-----|-----|--------|----------------------|
    | 0   | 0   | 0      | slow down to a stop  |
    | 1   | 2   | 0      | cruise straight      |
    | 2   | 5   | 0      | full speed straight  |
    | 3   | 1   | -pi/6  | slow, turn clockwise |
    | 4   | 1   | +pi/6  | slow, turn counter-clockwise |

    (The paper prints `(1, -pi/6)` twice; the fifth action is read as `+pi/6`.)

    ## Observation Space

    A float64 array of shape `(41, 5)`: one row per factor, row 0 the boat,
    rows 1-10 objects of type 1, 11-20 type 2, 21-30 type 3, 31-40 type 4
    (`info["object_types"]`). Each row is `(b, d, db, dd, nu)`:

    | Col | Observation                | Min    | Max   |
    |-----|----------------------------|--------|-------|
    | 0   | position b (horizontal)    | 0      | 200   |
    | 1   | position d (vertical)      | 0      | 200   |
    | 2   | velocity db                | -5     | 5     |
    | 3   | velocity dd                | -5     | 5     |
    | 4   | rotation speed nu (rad/step) | -pi/6 | pi/6 |

    **Note:** positions have wider Box bounds than `[0, 200]`. The shore
    ends the episode after the boat has crossed it, so the terminal
    observation has the boat just outside the lake, by at most one step's
    displacement `d = max_speed + 20 * noise_std` (6): the boat's bounds are
    `[-6, 206]`; in every non-terminal observation the boat is inside the
    lake. Objects float on past the shore (`object_shore="none"`, the
    default; see `docs/lake.md`), at most `max_steps * d` during an episode:
    their bounds are `[-1200, 1400]` (`[0, 200]` with `"reflect"`, where they
    bounce).

    ## Rewards

    | Event                                        | Reward |
    |----------------------------------------------|--------|
    | boat within 15 of the goal (150, 200)        | +10    |
    | boat leaves the lake (reaches the shore)     | -1     |
    | otherwise                                    | 0      |

    The goal lies on the upper shore; reaching it counts as the goal, not the
    shore. Discount `gamma = 0.98` (`env.unwrapped.domain.gamma`).

    ## Starting State

    The boat at `(20, 5, 0, 0.5, 0)` (Table 1); every object uniform over the
    state space. `reset(options={"state": s})` starts from a given `(41, 5)`
    state instead.

    ## Episode End

    1. Termination: the boat reaches the goal (+10) or the shore (-1).
    2. Truncation: `params.max_steps` (200) steps (Sec. 5.4). On the 200th
       step both flags can be true.

    ## Arguments

    | Parameter     | Type                 | Default          | Description                  |
    |---------------|----------------------|------------------|------------------------------|
    | `params`      | LakeParams or dict   | the paper's      | every constant of the task   |
    | `render_mode` | None or `"rgb_array"`| None             | `render()` returns an RGB frame |

    ```python
    >>> import gymnasium as gym, mtfactors
    >>> env = gym.make("mtfactors/LakeCrossing-v0", render_mode="rgb_array")
    >>> observation, info = env.reset(seed=0)
    >>> observation.shape, info["object_types"][:3]
    ((41, 5), array([0, 1, 1]))

    ```

    ## Vectorized environment

    `gym.make_vec("mtfactors/LakeCrossing-v0", num_envs=N,
    vectorization_mode="vector_entry_point")` builds a
    :class:`LakeCrossingVectorEnv`, whose rollouts equal those of
    `vectorization_mode="sync"` under the same seeds.

    ## Version History

    * v0: the paper's task (Table 1) with the open choices of `docs/lake.md`.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}
    action_space: spaces.Discrete  # (declared: gym.Env's is a Space)

    def __init__(self, params: LakeParams | dict[str, Any] | None = None, render_mode: str | None = None) -> None:
        self.domain = _make_domain(params)
        self.render_mode = _check_render_mode(render_mode, self.metadata["render_modes"])
        self.observation_space = _observation_space(self.domain)
        self.action_space = spaces.Discrete(self.domain.n_actions)
        self.state: np.ndarray | None = None
        self.steps = 0
        self._done = False

    def _info(self):
        return {"object_types": self.domain.object_types.copy()}

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.state = _initial_state(self.domain, self.np_random, options)
        self.steps = 0
        self._done = False
        return self.state.copy(), self._info()

    def step(self, action: int | np.integer) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self.state is None:
            raise RuntimeError("call reset() before step()")
        if self._done:
            raise RuntimeError("the episode has ended (terminated or truncated); call reset() before step()")
        action = _check_action(action, self.domain.n_actions)
        noise = self.np_random.standard_normal(self.state.shape)
        # The state and the action are valid (checked above and at reset): the step without the checks.
        next_state, reward_array, terminal_array = self.domain.step_unchecked(self.state, np.asarray(action), noise)
        reward = float(reward_array)
        terminated = bool(terminal_array)
        self.steps += 1
        truncated = self.steps >= self.domain.max_steps
        self.state = next_state
        self._done = terminated or truncated
        return next_state.copy(), reward, terminated, truncated, self._info()

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn(
                "render() called without a render mode; make the env with render_mode='rgb_array'"
            )
            return None
        if self.state is None:
            raise RuntimeError("call reset() before render()")
        from .render import render_frame

        return render_frame(self.domain, self.state, step=self.steps)


def _check_action(action, n_actions, name="action"):
    """One action index as an int, with a clear error."""
    array = np.asarray(action)
    if array.shape != () or not np.issubdtype(array.dtype, np.integer) or array.dtype == bool:
        raise ValueError(f"{name} must be one integer in [0, {n_actions - 1}], got {action!r}")
    return check_int(int(array), name, minimum=0, maximum=n_actions - 1)


class LakeCrossingVectorEnv(VectorEnv):
    """``num_envs`` lake crossings stepped together on the batched simulator.

    Equal, step for step and bit for bit, to
    ``gymnasium.vector.SyncVectorEnv`` over ``num_envs`` :class:`LakeCrossingEnv`
    under the same seeds: sub-environment ``i`` keeps its own generator
    (``reset(seed=s)`` seeds it with ``s + i``, or ``seed[i]`` for a list) and
    draws its own initial states and noise from it, in the order a single
    environment would; only the dynamics of all sub-environments are computed
    in one batched call.

    Autoreset follows Gymnasium's default ``AutoresetMode.NEXT_STEP``: when a
    sub-environment terminates or truncates, its final observation is returned
    as usual; on the *next* ``step`` its action is ignored, it is reset (an
    initial state drawn from its own generator, no seed) and returns that
    initial observation with reward 0 and both flags false.

    Parameters
    ----------
    num_envs : int
    params : LakeParams or dict, optional
    render_mode : None or "rgb_array"
        ``render()`` returns a tuple of one frame per sub-environment.

    Infos hold ``object_types`` of shape ``(num_envs, n_factors)`` and the
    mask ``_object_types``, as ``SyncVectorEnv`` builds them.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, params: LakeParams | dict[str, Any] | None = None,
                 render_mode: str | None = None) -> None:
        self.num_envs = check_int(num_envs, "num_envs", minimum=1)
        self.domain = _make_domain(params)
        self.render_mode = _check_render_mode(render_mode, self.metadata["render_modes"])
        self.single_observation_space = _observation_space(self.domain)
        self.single_action_space = spaces.Discrete(self.domain.n_actions)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._rngs: list[np.random.Generator | None] = [None] * self.num_envs
        self.states: np.ndarray | None = None
        self.steps = np.zeros(self.num_envs, dtype=np.int64)
        self._autoreset = np.zeros(self.num_envs, dtype=bool)

    def _infos(self, mask=None):
        """Batched infos as ``SyncVectorEnv`` builds them: rows of the
        sub-environments that reported (``mask``), zeros elsewhere."""
        mask = np.ones(self.num_envs, dtype=bool) if mask is None else mask
        return {
            "object_types": np.where(mask[:, None], self.domain.object_types, 0),
            "_object_types": mask.copy(),
        }

    def _seeds(self, seed):
        if seed is None:
            return [None] * self.num_envs
        if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            return [int(seed) + i for i in range(self.num_envs)]
        seeds = list(seed) if isinstance(seed, (list, tuple)) else None
        if seeds is None or len(seeds) != self.num_envs:
            raise ValueError(f"seed must be None, an int or a list of {self.num_envs} ints/None, got {seed!r}")
        return seeds

    def reset(self, *, seed: int | list[int | None] | tuple[int | None, ...] | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every sub-environment (``seed``: None, an int ``s`` giving
        ``s + i`` to sub-environment ``i``, or a list of ``num_envs`` seeds).
        ``options={"state": s}`` starts every sub-environment from ``s``;
        ``options={"reset_mask": m}`` resets only the sub-environments where
        the bool array ``m`` is true, as ``SyncVectorEnv`` does."""
        seeds = self._seeds(seed)
        options = dict(options) if options else {}
        mask = options.pop("reset_mask", None)
        if mask is None:
            mask = np.ones(self.num_envs, dtype=bool)
        elif self.states is None:
            raise RuntimeError("options['reset_mask'] needs a first reset() of every sub-environment")
        else:
            mask = np.asarray(mask)
            if mask.shape != (self.num_envs,) or mask.dtype != bool or not mask.any():
                raise ValueError(
                    f"options['reset_mask'] must be a bool array of shape ({self.num_envs},) with a True, got {mask!r}"
                )
        super().reset(seed=seeds[0])
        if self.states is None:
            self.states = np.empty((self.num_envs, self.domain.n_factors, self.domain.factor_dim))
        for i in np.flatnonzero(mask):
            # What gymnasium.Env.reset(seed=...) does for a single environment.
            if seeds[i] is not None or self._rngs[i] is None:
                self._rngs[i], _ = seeding.np_random(seeds[i])
            self.states[i] = _initial_state(self.domain, self._rngs[i], options or None)
        self.steps[mask] = 0
        self._autoreset[mask] = False
        return self.states.copy(), self._infos(mask)

    def step(self, actions: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if self.states is None:
            raise RuntimeError("call reset() before step()")
        actions = np.asarray(actions)
        if (actions.shape != (self.num_envs,) or not np.issubdtype(actions.dtype, np.integer)
                or actions.dtype == bool):
            raise ValueError(
                f"actions must be {self.num_envs} integers in [0, {self.domain.n_actions - 1}], got {actions!r}"
            )
        moving = ~self._autoreset
        bad = moving & ((actions < 0) | (actions >= self.domain.n_actions))
        if np.any(bad):
            raise ValueError(f"actions must be in [0, {self.domain.n_actions - 1}], got {actions[bad][0]}")
        domain = self.domain
        rewards = np.zeros(self.num_envs)
        terminated = np.zeros(self.num_envs, dtype=bool)
        truncated = np.zeros(self.num_envs, dtype=bool)
        index = np.flatnonzero(moving)
        for i in np.flatnonzero(self._autoreset):
            self.states[i] = domain.sample_initial(self._rngs[i])
            self.steps[i] = 0
        if index.size:
            # The first reset() sets every generator (a partial reset needs one first).
            noise = np.stack([self._rngs[i].standard_normal(self.states.shape[1:])  # type: ignore[union-attr]
                              for i in index])
            # The states and the actions are valid (checked above and at reset): the step without the checks.
            next_states, rewards[index], terminated[index] = domain.step_unchecked(
                self.states[index], actions[index].astype(np.int64), noise)
            self.steps[index] += 1
            truncated[index] = self.steps[index] >= domain.max_steps
            self.states[index] = next_states
        self._autoreset = terminated | truncated
        return self.states.copy(), rewards, terminated, truncated, self._infos()

    def render(self) -> tuple[np.ndarray, ...] | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without a render mode; use render_mode='rgb_array'")
            return None
        if self.states is None:
            raise RuntimeError("call reset() before render()")
        from .render import render_frame

        return tuple(render_frame(self.domain, state, step=int(step))
                     for state, step in zip(self.states, self.steps, strict=True))
