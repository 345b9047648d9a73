"""``mtfactors learn``: the online agent (beyond the paper), resumable round by round.

Round 0 runs random episodes; every later round fits MT- or ST-factors on all
the transitions so far, Fitted-Q on the model's agent alone, evaluates the
lookahead policy and gathers its episodes (see :mod:`mtfactors.online`). The
run directory ``--out`` holds ``config.json``, ``rounds/round-XXX.npz``,
``curve.csv``, ``curve.png`` and ``report.md``; the same command again skips
the finished rounds (and a larger ``--rounds`` extends the run).
"""

from __future__ import annotations

import sys
from typing import TYPE_CHECKING, Any

from ._options import (
    FITTED_Q_OPTIONS,
    LOOKAHEAD_OPTIONS,
    MODEL_OPTIONS,
    add_domain_option,
    add_planning_options,
    domain_from_option,
    fitted_q_option,
    lookahead_option,
)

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
    parser.add_argument("--max-steps", type=int, default=None,
                        help="steps per episode at most (default: the domain's episode length, max_steps: 200 for the "
                        "lake, 150 for the beads)")
    parser.add_argument("--bonus", choices=("none", "count", "variance"), default="none",
                        help="exploration bonus of the gathering lookahead (default none)")
    parser.add_argument("--beta", type=float, default=None,
                        help="weight of the bonus in reward units (default: the domain's for the form, the lake's "
                        "0.1 for count and 0.02 for variance)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--out", required=True,
                        help="run directory (created; the same one resumes; locked while a run writes it)")
    parser.add_argument("--components", type=int, default=None,
                        help="MT-factors' number of types C (mt only; default: chosen by holdout from 2 4 6)")
    parser.add_argument("--ridge", type=float, default=None,
                        help="ridge lambda of Gaussian factors (default: chosen by holdout from 1 0.1 0.01)")
    parser.add_argument("--alpha", type=float, default=None,
                        help="Dirichlet alpha of categorical factors (default: chosen by holdout from 0.5 2 8)")
    parser.add_argument("--gibbs-samples", type=int, default=10, help="Gibbs samples K per E-step (mt; default 10)")
    parser.add_argument("--max-iter", type=int, default=30, help="Gibbs EM iterations at most (mt; default 30)")
    parser.add_argument("--n-init", type=int, default=3, help="random starts of MT-factors' EM (mt; default 3)")
    add_planning_options(parser, fqi_samples_help="Fitted-Q transitions of the agent alone per round (default "
                         "{default}, footnote 5; 5000 makes a small run small)")
    add_domain_option(parser)
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(run=run)


#: The option of each parameter of the online agent that the command sets.
AGENT_OPTIONS = {"rounds": "--rounds", "episodes_per_round": "--episodes-per-round",
                 "initial_random_episodes": "--initial-episodes", "eval_episodes": "--eval-episodes",
                 "max_steps": "--max-steps", "random_state": "--seed"}


def run(args: argparse.Namespace) -> int:
    from .._io import plural
    from .._rundir import OtherConfigurationError
    from .._validation import parameters_named
    from ..domain import Domain
    from ..models import MTFactors, STFactors, default_grid
    from ..online import OnlineAgent

    # Every option before any work, checked by the classes they belong to and named as on the command line.
    if args.method == "st" and args.components is not None:
        raise ValueError("--components is for --method mt only")
    q_function = fitted_q_option(args)
    lookahead = lookahead_option(args)
    if args.method == "mt":
        model: MTFactors | STFactors = MTFactors(n_gibbs_samples=args.gibbs_samples, max_iter=args.max_iter,
                                                 n_init=args.n_init)
    else:
        model = STFactors()
    domain = domain_from_option(args.domain, Domain)
    family = model.set_params(domain=domain).family
    regulariser = "alpha" if family == "categorical" else "ridge"
    for name in ("ridge", "alpha"):
        if name != regulariser and getattr(args, name) is not None:
            raise ValueError(f"--{name} is for {'Gaussian' if name == 'ridge' else 'categorical'} factors; this "
                             f"domain's factors are {'categorical' if family == 'categorical' else 'real'}: use "
                             f"--{regulariser}")
    chosen = (("n_components", args.components), (regulariser, getattr(args, regulariser)))
    fixed = {name: value for name, value in chosen
             if value is not None and (args.method == "mt" or name == regulariser)}
    grid = {name: values for name, values in default_grid(args.method, family).items() if name not in fixed}
    agent = OnlineAgent(
        domain, model=model.set_params(**fixed), model_grid=grid or None,
        q_function=q_function, lookahead=lookahead, rounds=args.rounds, episodes_per_round=args.episodes_per_round,
        initial_random_episodes=args.initial_episodes, eval_episodes=args.eval_episodes, max_steps=args.max_steps,
        random_state=args.seed,
    )
    with parameters_named({**MODEL_OPTIONS, **AGENT_OPTIONS, **FITTED_Q_OPTIONS, **LOOKAHEAD_OPTIONS}):
        agent.check_params(resumable=True)  # the rest (memory, the bonus weight) before the run directory
    try:
        agent.run(args.out, progress=not args.quiet)
    except OtherConfigurationError as error:
        raise ValueError(error.message(_option_of, "use another --out, or that run's settings (its config.json); "
                                       "a larger --rounds extends it")) from None
    last = agent.curve_[-1]
    done = f"{len(agent.rounds_run_)} run, {len(agent.rounds_loaded_)} already done"
    print(f"{args.out}: {plural(len(agent.curve_), 'round')} ({done}); last round: {last['steps']} steps, value "
          f"{last['value']:.3f}, success {100 * last['success']:.0f}%; {agent.seconds_:.1f} s", file=sys.stdout)
    return 0


def _option_of(setting: str) -> str:
    """The option that sets a learn run's configuration ``setting`` (a dotted path of its config.json)."""
    section, _, name = setting.rpartition(".")
    options = {"": {**AGENT_OPTIONS, "method": "--method", "seed": "--seed"}, "model.fixed": MODEL_OPTIONS,
               "model.grid": MODEL_OPTIONS, "fitted_q": FITTED_Q_OPTIONS, "lookahead": LOOKAHEAD_OPTIONS}
    if section in options and name in options[section]:
        return options[section][name]
    if setting.split(".")[0] == "domain":
        return f"--domain ({setting})"
    return setting

