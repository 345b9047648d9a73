"""``mtfactors evaluate``: run one of the paper's policies on the lake (Sec. 5.3-5.4).

What each policy needs, learned on the way:

* ``random``: nothing.
* ``plain-fqi``: the Q-function of the agent alone (Fitted-Q on transitions
  from the learned no-interaction model of the agent, footnote 5), greedy.
* ``true-model``: the same Q-function, lookahead on the simulator itself.
* ``st`` / ``mt``: the same Q-function, lookahead with the learned model.

The agent model behind the Q-function is ``--model`` when given, else
ST-factors selected and fitted (holdout over the paper's ridge grid) on
``--samples`` uniform transitions (``collect_uniform``, 12,000 by default:
footnote 6), as in the experiment; ``mt`` without ``--model`` selects and
fits MT-factors on the same data. One seed gives five independent streams:
data, ST fit, MT fit, Fitted-Q, evaluation.
"""

from __future__ import annotations

import json
import sys
import time
from typing import TYPE_CHECKING, Any

from ._options import (
    add_domain_option,
    add_objects_option,
    add_planning_options,
    fitted_q_option,
    lookahead_option,
    sized_domain_option,
)

if TYPE_CHECKING:
    import argparse


def add_parser(subparsers: argparse._SubParsersAction[Any]) -> None:
    from ..planning import POLICIES

    parser = subparsers.add_parser(
        "evaluate",
        help="run a policy (mt, st, plain-fqi, true-model, random) on the lake: value and success rate",
        description="Learn what the policy needs (model, Fitted-Q on the agent alone), then run it for "
        "--episodes episodes from the paper's initial state (Sec. 5.4).",
    )
    parser.add_argument("--policy", choices=POLICIES, required=True,
                        help="mt / st: the lookahead with MT- or ST-factors; plain-fqi: greedy on the Q-function; "
                        "true-model: the lookahead on the simulator; random")
    parser.add_argument("--model", help="a fitted model (.npz from `mtfactors fit`): the lookahead model and "
                        "the agent model behind the Q-function (default: none, models fitted on --samples uniform "
                        "transitions)")
    parser.add_argument("--samples", type=int, default=12000,
                        help="uniform training transitions collected when no --model is given (default 12000)")
    parser.add_argument("--episodes", type=int, default=100, help="episodes (default 100)")
    parser.add_argument("--max-steps", type=int, default=200, help="steps per episode (default 200)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    add_planning_options(parser, fqi_samples_help="Fitted-Q transitions of the agent alone (default {default}, "
                         "footnote 5)")
    add_domain_option(parser)
    add_objects_option(parser)
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON line")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from .._params import clone
    from .._validation import check_memory
    from ..domain import Domain
    from ..planning import evaluate, make_policy, summary

    if args.policy == "random" and args.model is not None:
        raise ValueError("--model is not used by --policy random")
    # Every option and the model file before the (possibly minutes-long) fits.
    minimums = (("--samples", args.samples, 1), ("--episodes", args.episodes, 1), ("--seed", args.seed, 0),
                ("--max-steps", args.max_steps, 1))
    for option, value, minimum in minimums:
        if value < minimum:
            raise ValueError(f"{option} must be >= {minimum}, got {value}")
    q_template = fitted_q_option(args)
    lookahead = lookahead_option(args)
    domain = sized_domain_option(args, Domain)
    check_memory(8 * args.episodes * (args.max_steps + 2) * domain.n_factors * domain.factor_dim,
                 f"--episodes {args.episodes} x --max-steps {args.max_steps}", "evaluate fewer episodes")
    loaded = None
    if args.model is not None:
        from ..models import MTFactors, STFactors, load_model

        loaded = load_model(args.model, domain=domain)
        kind = {MTFactors: "mt", STFactors: "st"}[type(loaded)]
        if args.policy in ("mt", "st") and kind != args.policy:
            raise ValueError(f"--policy {args.policy} needs a {args.policy.upper()}-factors model; {args.model} "
                             f"holds {kind.upper()}-factors")
    start = time.perf_counter()
    data_rng, st_rng, mt_rng, q_rng, eval_rng = np.random.default_rng(args.seed).spawn(5)
    info = {"policy": args.policy, "domain": args.domain, "seed": args.seed}
    model = q_function = None
    opponents = bool(getattr(domain, "plays_opponents", False))  # a population to play: no agent-alone Q
    if opponents and args.policy == "plain-fqi":
        raise ValueError(f"--policy plain-fqi needs a Q-function of the agent alone; --domain {args.domain} is a "
                         "population of opponents to play: use mt, st, true-model or random")
    if args.policy != "random" and opponents:
        if args.policy != "true-model":
            model, _ = _models(args, loaded, domain, data_rng, st_rng, mt_rng, info)
    elif args.policy != "random":
        model, agent_model = _models(args, loaded, domain, data_rng, st_rng, mt_rng, info)
        q_function = clone(q_template, random_state=q_rng).fit(agent_model, domain=domain, progress=True)
        start_state = np.asarray(domain.sample_initial(np.random.default_rng(0)))[0]
        info["fqi"] = {**{name: getattr(q_template, name) for name in ("n_samples", "n_iterations", "n_estimators",
                                                                       "n_frozen_iterations", "backend")},
                       "min_samples_leaf": q_function.min_samples_leaf_,
                       "q_start": q_function.q_values(start_state).tolist()}
        if args.policy in ("mt", "st", "true-model"):
            info["lookahead"] = {k: v for k, v in lookahead.to_config().items() if not k.startswith("bonus")}
    policy = make_policy(args.policy, domain, model=model, q_function=q_function, lookahead=lookahead)
    result = evaluate(policy, n_episodes=args.episodes, max_steps=args.max_steps, random_state=eval_rng,
                      domain=domain, progress=True)
    out = {**info, **summary(result), "seconds": time.perf_counter() - start,
           "evaluation_seconds": result["seconds"]}
    if args.json:
        print(json.dumps(out))
    else:
        print(f"{args.policy}: value {out['value']:.3f}, success {100 * out['success_rate']:.0f}% "
              f"over {out['n_episodes']} episodes (mean length {out['mean_length']:.1f}), "
              f"{out['seconds']:.1f} s", file=sys.stdout)
    return 0


def _models(args, loaded, domain, data_rng, st_rng, mt_rng, info):
    """(lookahead model or None, agent model behind the Q-function); ``loaded``: the model of --model."""
    from ..models import select_model

    if loaded is not None:
        info["model"] = args.model
        return loaded, loaded
    from ..data import collect_uniform

    data = collect_uniform(args.samples, random_state=data_rng, domain=domain)
    info["samples"] = args.samples
    agent_model = select_model(data, "st", random_state=st_rng, domain=domain)
    if args.policy == "mt":
        return select_model(data, "mt", random_state=mt_rng, domain=domain), agent_model
    return (agent_model if args.policy == "st" else None), agent_model
