"""``mtfactors learn``: the online agent (beyond the paper, issue 14), resumable round by round.

Round 0 runs random episodes; every later round fits MT- or ST-factors on all
the transitions so far, Fitted-Q on the model's agent alone, evaluates the
lookahead policy and gathers its episodes (see :mod:`mtfactors.agent`). The
run directory ``--out`` holds ``config.json``, ``rounds/round-XXX.npz``,
``curve.csv``, ``curve.png`` and ``report.md``; the same command again skips
the finished rounds (and a larger ``--rounds`` extends the run).
"""

from __future__ import annotations

import sys
from typing import TYPE_CHECKING, Any

from ._options import add_domain_option, add_planning_options, check_planning_options, domain_from_option

if TYPE_CHECKING:
    import argparse


def add_parser(subparsers: argparse._SubParsersAction[Any]) -> None:
    parser = subparsers.add_parser(
        "learn",
        help="an online agent on the lake (or --domain): gather episodes, fit MT/ST-factors and Fitted-Q, plan, repeat",
        description="Beyond the paper: the agent gathers its own data. Round 0 runs --initial-episodes episodes of "
        "the random policy; every later round fits the transition model (--method) on all the transitions so far, "
        "Fitted-Q on its agent-alone model, runs --eval-episodes evaluation episodes of the lookahead policy (not "
        "counted as steps) and gathers --episodes-per-round episodes with it (with the exploration --bonus), all "
        "in one batch. Writes config.json, rounds/round-XXX.npz, curve.csv, curve.png and report.md into --out "
        "after every round; the same command again resumes (finished rounds are kept), a larger --rounds extends "
        "the run, another setting is refused.",
    )
    parser.add_argument("--method", choices=("mt", "st"), default="mt",
                        help="the transition model: MT-factors or ST-factors (default mt)")
    parser.add_argument("--rounds", type=int, default=5, help="learning rounds after the random round 0 (default 5)")
    parser.add_argument("--episodes-per-round", type=int, default=10,
                        help="episodes gathered per learning round (default 10)")
    parser.add_argument("--initial-episodes", type=int, default=10,
                        help="random episodes of round 0 (default 10)")
    parser.add_argument("--eval-episodes", type=int, default=20,
                        help="evaluation episodes of every round's policy, without bonus, not gathered (default 20)")
    parser.add_argument("--max-steps", type=int, default=200, help="steps per episode at most (default 200)")
    parser.add_argument("--bonus", choices=("none", "count", "variance"), default="none",
                        help="exploration bonus of the gathering lookahead (default none)")
    parser.add_argument("--beta", type=float, default=0.0, help="weight of the bonus (default 0; > 0 with a bonus)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--out", required=True,
                        help="run directory (created; the same one resumes; locked while a run writes it)")
    parser.add_argument("--components", type=int, default=None,
                        help="MT-factors' number of types C (mt only; default: chosen by holdout from 2 4 6)")
    parser.add_argument("--ridge", type=float, default=None,
                        help="ridge lambda (default: chosen by holdout from 1 0.1 0.01)")
    parser.add_argument("--gibbs-samples", type=int, default=10, help="Gibbs samples K per E-step (mt; default 10)")
    parser.add_argument("--max-iter", type=int, default=30, help="Gibbs EM iterations at most (mt; default 30)")
    parser.add_argument("--n-init", type=int, default=3, help="random starts of MT-factors' EM (mt; default 3)")
    add_planning_options(parser, fqi_samples_help="Fitted-Q transitions of the agent alone per round (default "
                         "500000, footnote 5; 5000 makes a small run small)")
    add_domain_option(parser)
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import math

    from ..agent import OnlineAgent
    from ..domain import Domain

    # Every option before any work, named as on the command line.
    minimums = (("--rounds", args.rounds, 0), ("--episodes-per-round", args.episodes_per_round, 1),
                ("--initial-episodes", args.initial_episodes, 1), ("--eval-episodes", args.eval_episodes, 1),
                ("--max-steps", args.max_steps, 1), ("--seed", args.seed, 0),
                ("--gibbs-samples", args.gibbs_samples, 1), ("--max-iter", args.max_iter, 1),
                ("--n-init", args.n_init, 1))
    for option, value, minimum in minimums:
        if value < minimum:
            raise ValueError(f"{option} must be >= {minimum}, got {value}")
    if args.components is not None and args.components < 1:
        raise ValueError(f"--components must be >= 1, got {args.components}")
    if args.method == "st" and args.components is not None:
        raise ValueError("--components is for --method mt only")
    check_planning_options(args)
    for option, value in (("--beta", args.beta), ("--ridge", args.ridge)):
        if value is not None and not (math.isfinite(value) and value >= 0):
            raise ValueError(f"{option} must be a finite number >= 0, got {value}")
    bonus = None if args.bonus == "none" else args.bonus
    if bonus is None and args.beta != 0:
        raise ValueError(f"--beta {args.beta:g} needs --bonus count or variance")
    if bonus is not None and not args.beta > 0:
        raise ValueError(f"--bonus {bonus} needs --beta > 0, got {args.beta:g}")
    agent = OnlineAgent(
        domain_from_option(args.domain, Domain), method=args.method, rounds=args.rounds,
        episodes_per_round=args.episodes_per_round,
        initial_random_episodes=args.initial_episodes, eval_episodes=args.eval_episodes, max_steps=args.max_steps,
        bonus=bonus, bonus_beta=args.beta, n_components=args.components, ridge=args.ridge,
        n_gibbs_samples=args.gibbs_samples, max_iter=args.max_iter, n_init=args.n_init,
        fqi_samples=args.fqi_samples, fqi_iterations=args.fqi_iterations, fqi_estimators=args.fqi_trees,
        fqi_min_samples_leaf=tuple(args.fqi_leaf) if args.fqi_leaf else (1, 2, 5, 10, 20, 50),
        fqi_frozen_iterations=args.fqi_frozen, fqi_backend=args.fqi_backend, depth=args.depth,
        n_rollouts=args.rollouts, common_random_numbers=args.crn, noise_scale=args.noise_scale,
        random_state=args.seed,
    )
    agent.configuration(resumable=True)  # the rest (a bonus this version lacks, memory) before the run directory
    agent.run(args.out, progress=not args.quiet)
    last = agent.curve_[-1]
    done = f"{len(agent.rounds_run_)} run, {len(agent.rounds_loaded_)} already done"
    print(f"{args.out}: {len(agent.curve_)} rounds ({done}); last round: {last['steps']} steps, value "
          f"{last['value']:.3f}, success {100 * last['success']:.0f}%; {agent.seconds_:.1f} s", file=sys.stdout)
    return 0
