"""Running a policy on the true lake (Sec. 5.4): value and success rate.

All episodes advance together as one batch. Each episode has its own
Generator, spawned from the top-level one, and from it three streams: its
initial state, the noise of the true dynamics (drawn up front, shape
``(max_steps, n_factors, D)``) and its policy's randomness. The batch goes
through the domain's ``transition_with_noise`` (the simulator's step from
given noise), so that an episode's
course depends on its own streams only: the batched evaluation equals running
the episodes one by one, whatever the batch, and the same seed gives the same
result.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from .._progress import progress_bar
from .._validation import RandomState, check_int, check_memory, check_random_state
from ..domain import EvaluationDomain, Policy
from ..envs import resolve_domain


def evaluate(policy: Policy, n_episodes: int = 100, max_steps: int = 200, random_state: RandomState = None,
             domain: EvaluationDomain | None = None, progress: bool = False,
             keep_transitions: bool = False) -> dict[str, Any]:
    """Run ``n_episodes`` episodes of ``policy`` from the paper's initial state.

    Each episode starts at ``domain.sample_initial`` (the boat at its start,
    the objects uniform) and ends at a terminal state (goal or shore) or
    after ``max_steps`` steps. Its return is ``sum_t gamma^t r_t`` with the
    true reward.

    Parameters
    ----------
    policy : object with ``act(states, rngs) -> actions``
        ``states`` (B, n_factors, D), ``rngs`` a list of B Generators;
        see :mod:`mtfactors.planning.policies`.
    n_episodes : int, default 100
    max_steps : int, default 200
    random_state : None, int or numpy.random.Generator
    domain : EvaluationDomain, optional
        The true environment. By default the policy's ``domain`` (every
        policy of :mod:`mtfactors.planning` has one), else the paper's lake.
    progress : bool
        Show a tqdm progress bar over the steps.
    keep_transitions : bool, default False
        Also return every transition of every episode (the online agent's
        data, the online agent): ``transitions``
        (:class:`~mtfactors.data.Transitions`, episode after episode, each in
        time order, the terminal step included and nothing after it) and
        ``episode`` (the episode of each transition). The episodes are the
        same either way.

    Returns
    -------
    dict
        ``returns`` (n_episodes,) discounted returns, ``success`` (bool,
        reached the goal), ``lengths`` (steps taken), and the summary:
        ``value`` (mean discounted return, the paper's value),
        ``success_rate``, ``mean_length``, ``n_episodes``, ``max_steps``,
        ``seconds``.
    """
    if not callable(getattr(policy, "act", None)):
        raise TypeError(f"policy must provide act(states, rngs), got {type(policy).__name__}")
    n_episodes = check_int(n_episodes, "n_episodes", minimum=1)
    max_steps = check_int(max_steps, "max_steps", minimum=1)
    domain = resolve_domain(domain if domain is not None else getattr(policy, "domain", None), EvaluationDomain)
    # The noise of every episode is drawn up front (and the kept states and next states, if asked):
    # refuse before allocating what cannot fit.
    per_step = 3 if keep_transitions else 1
    check_memory(8 * n_episodes * (per_step * max_steps + 2) * int(domain.n_factors) * int(domain.factor_dim),
                 f"evaluate: n_episodes={n_episodes} x max_steps={max_steps}", "evaluate fewer episodes at a time")
    rng = check_random_state(random_state)
    start_time = time.perf_counter()
    streams = [episode.spawn(3) for episode in rng.spawn(n_episodes)]
    states = np.stack([domain.sample_initial(init) for init, _, _ in streams])
    noise_shape = (max_steps, domain.n_factors, domain.factor_dim)
    noise = np.stack([env.standard_normal(noise_shape) for _, env, _ in streams])
    policy_rngs = [own for _, _, own in streams]

    returns = np.zeros(n_episodes)
    success = np.zeros(n_episodes, dtype=bool)
    lengths = np.zeros(n_episodes, dtype=np.int64)
    running = np.ones(n_episodes, dtype=bool)
    kept: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
    discount = 1.0
    bar = progress_bar(max_steps, progress, "episodes", "step")
    try:
        for t in range(max_steps):
            index = np.flatnonzero(running)
            current = states[index]
            actions = np.asarray(policy.act(current, [policy_rngs[i] for i in index]))
            if actions.shape != (index.size,) or not np.issubdtype(actions.dtype, np.integer):
                raise ValueError(
                    f"policy.act must return {index.size} integer actions, got shape {actions.shape} "
                    f"dtype {actions.dtype}"
                )
            following = domain.transition_with_noise(current, actions, noise[index, t])
            returns[index] += discount * domain.reward(current, actions, following)
            success[index] |= domain.at_goal(following)
            lengths[index] += 1
            if keep_transitions:
                kept.append((index, current, actions.astype(np.int64), np.asarray(following, dtype=float)))
            states[index] = following
            running[index] = ~domain.terminal(following)
            discount *= domain.gamma
            bar.update(1)
            bar.set_postfix(running=int(running.sum()))
            if not running.any():
                break
    finally:
        bar.close()
    out: dict[str, Any] = {} if not keep_transitions else _kept_transitions(kept, domain)
    return {
        **out,
        "returns": returns,
        "success": success,
        "lengths": lengths,
        "value": float(returns.mean()),
        "success_rate": float(success.mean()),
        "mean_length": float(lengths.mean()),
        "n_episodes": n_episodes,
        "max_steps": max_steps,
        "seconds": time.perf_counter() - start_time,
    }


def _kept_transitions(kept, domain):
    """``transitions`` and ``episode`` of the kept steps, episode after episode, each in time order."""
    from ..data import Transitions

    episode = np.concatenate([index for index, _, _, _ in kept])
    order = np.argsort(episode, kind="stable")
    config = getattr(domain, "to_config", None)
    transitions = Transitions(
        np.concatenate([s for _, s, _, _ in kept])[order], np.concatenate([a for _, _, a, _ in kept])[order],
        np.concatenate([n for _, _, _, n in kept])[order], getattr(domain, "object_types", None),
        n_actions=int(domain.n_actions), domain=config() if callable(config) else None,
    )
    return {"transitions": transitions, "episode": episode[order]}


def summary(result: Mapping[str, Any]) -> dict[str, Any]:
    """The JSON-ready summary of :func:`evaluate`'s result (no per-episode arrays)."""
    keys = ("value", "success_rate", "mean_length", "n_episodes", "max_steps", "seconds")
    return {key: result[key] for key in keys}
