"""Value and success rate of the uniform random policy on the lake (Sec. 5.4).

Usage: ``python -m benchmarks.random_policy [--episodes 100] [--trials 10] [--seed 0]``

Runs ``trials`` x ``episodes`` episodes of the uniform random policy from the
paper's initial state (boat at (20, 5, 0, 0.5, 0), objects uniform), each at
most ``max_steps`` = 200 steps, on :class:`LakeCrossingVectorEnv` (one
sub-environment per episode, seeded ``seed + trial * episodes + i``; the
actions from ``numpy.random.default_rng([seed, trial])``). Value = mean
discounted return (gamma = 0.98), success = share of episodes that reach the
goal, as in the paper, whose Random row is value -0.3, success 0%.
Prints a JSON summary and a markdown table (``docs/lake.md`` cites it).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from mtfactors.envs.gym_env import LakeCrossingVectorEnv
from mtfactors.envs.lake import LakeParams


def random_policy_episodes(n_episodes=100, seed=0, trial=0, params=None):
    """One trial: ``n_episodes`` random-policy episodes from the initial state.

    Returns
    -------
    dict of arrays of shape (n_episodes,)
        ``discounted_return``, ``length`` (steps), ``outcome``
        (``"goal"``, ``"shore"`` or ``"truncated"``).
    """
    env = LakeCrossingVectorEnv(n_episodes, params=params)
    gamma = env.domain.gamma
    env.reset(seed=seed + trial * n_episodes)
    rng = np.random.default_rng([seed, trial])
    returns = np.zeros(n_episodes)
    length = np.zeros(n_episodes, dtype=np.int64)
    outcome = np.full(n_episodes, "truncated", dtype=object)
    running = np.ones(n_episodes, dtype=bool)
    t = 0
    while running.any():
        actions = rng.integers(env.single_action_space.n, size=n_episodes)
        _, reward, terminated, truncated, _ = env.step(actions)
        returns[running] += gamma**t * reward[running]
        ended = running & (terminated | truncated)
        length[ended] = t + 1
        outcome[ended & terminated & (reward > 0)] = "goal"
        outcome[ended & terminated & (reward <= 0)] = "shore"
        running &= ~ended
        t += 1
    return {"discounted_return": returns, "length": length, "outcome": outcome}


def summarise(episodes):
    lengths = episodes["length"]
    outcome = episodes["outcome"]
    shore = outcome == "shore"
    return {
        "value": float(episodes["discounted_return"].mean()),
        "success": float(np.mean(outcome == "goal")),
        "shore": float(np.mean(shore)),
        "truncated": float(np.mean(outcome == "truncated")),
        "mean_length": float(lengths.mean()),
        "shore_length_quartiles": ([float(q) for q in np.percentile(lengths[shore], [25, 50, 75])]
                                   if shore.any() else None),
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--trials", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--object-shore", choices=["none", "reflect"], default=None,
                        help="override LakeParams.object_shore (default: the package default)")
    args = parser.parse_args(argv)
    params = LakeParams() if args.object_shore is None else LakeParams(object_shore=args.object_shore)
    trials = [random_policy_episodes(args.episodes, args.seed, trial, params) for trial in range(args.trials)]
    per_trial = [summarise(t) for t in trials]
    pooled = summarise({key: np.concatenate([t[key] for t in trials]) for key in trials[0]})
    values = np.array([s["value"] for s in per_trial])
    successes = np.array([s["success"] for s in per_trial])
    pooled["value_std_over_trials"] = float(values.std(ddof=1)) if len(values) > 1 else 0.0
    pooled["success_std_over_trials"] = float(successes.std(ddof=1)) if len(values) > 1 else 0.0
    pooled["trial_0"] = per_trial[0]
    print(json.dumps({"episodes": args.episodes, "trials": args.trials, "seed": args.seed,
                      "object_shore": params.object_shore, **pooled}, indent=1))
    lengths = np.concatenate([t["length"] for t in trials])
    histogram, edges = np.histogram(lengths, bins=[1, 11, 26, 51, 101, 200, 201])
    print("\n| episode length | share |\n|---|---|")
    for count, lo, hi in zip(histogram, edges[:-1], edges[1:], strict=True):
        print(f"| {lo}-{hi - 1} | {count / lengths.size:.1%} |")


if __name__ == "__main__":
    main()
