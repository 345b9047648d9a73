"""``mtfactors fit``: fit ST-factors or MT-factors to transitions and save the model.

With ``--select`` the hyperparameters are chosen by
:func:`mtfactors.models.select_model` (2/3 train, 1/3 validation over the
paper's grid, then a refit on all data; for a domain with categorical
numbers the Dirichlet ``--alpha`` takes the ridge's place) and the reported
held-out log-likelihood is the validation score of the chosen grid point.
Without it, the given ``--components``/``--ridge`` (or ``--alpha``) are used: ``select_model`` over the
grid of that one point, i.e. the model is first fitted on a random 2/3 of the
data and scored on the other 1/3 (the reported held-out log-likelihood), then
refitted on all data, which is the model saved. The summary is one JSON line.
"""

from __future__ import annotations

import itertools
import json
import time
import warnings
from typing import TYPE_CHECKING, Any

from ._options import MODEL_OPTIONS, add_domain_option, domain_from_option

if TYPE_CHECKING:
    import argparse


def add_parser(subparsers: argparse._SubParsersAction[Any]) -> None:
    parser = subparsers.add_parser(
        "fit",
        help="fit ST-factors or MT-factors to transitions (.npz) and save the model",
        description="Fit a factored transition model (ST-factors: one model per factor and dependency "
        "tuple; MT-factors: objects grouped into latent types by EM; Gaussian for real numbers, categorical for "
        "the domain's categorical numbers) to the transitions in DATA, with given "
        "hyperparameters or chosen by holdout (--select), and save it as .npz. Prints a JSON summary with the "
        "held-out log-likelihood (validation third of a 2/3-1/3 split).",
    )
    parser.add_argument("data", help="transitions (.npz from `mtfactors collect`)")
    parser.add_argument("--method", choices=("mt", "st"), required=True, help="mt = MT-factors, st = ST-factors")
    parser.add_argument("--components", type=int, default=None,
                        help="number of object types C (mt only; default 4)")
    parser.add_argument("--ridge", type=float, default=None, help="ridge lambda (Gaussian factors; default 0.1)")
    parser.add_argument("--alpha", type=float, default=None,
                        help="Dirichlet concentration (categorical factors; default 2)")
    parser.add_argument("--prior", choices=("pooled", "uniform", "prefix"), default="pooled",
                        help="centre of the categorical models' prior (default pooled: all rows of the tuple length)")
    parser.add_argument("--select", action="store_true",
                        help="choose C and lambda by holdout over the paper's grid (C in 2,4,6; lambda in 1,0.1,0.01; "
                        "categorical factors: alpha in 0.5,2,8 instead of lambda)")
    parser.add_argument("--gibbs-samples", type=int, default=10, help="Gibbs samples K per E-step (mt; default 10)")
    parser.add_argument("--max-iter", type=int, default=30, help="Gibbs EM iterations at most (mt; default 30)")
    parser.add_argument("--extra-features", action="store_true",
                        help="beyond the paper: add the domain's per-factor extra features to the quadratic ones")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--out", required=True, help="output model file (.npz)")
    add_domain_option(parser, default=None, where="the data file")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> None:
    import numpy as np
    from sklearn.exceptions import ConvergenceWarning

    from .._validation import check_random_state, parameters_named
    from ..data import Transitions
    from ..domain import FactoredDomain
    from ..models import MTFactors, STFactors, default_grid, select_model

    start = time.perf_counter()
    if args.select and (args.components is not None or args.ridge is not None or args.alpha is not None):
        raise ValueError("--select chooses C and lambda (or alpha) itself: drop --components/--ridge/--alpha")
    if args.method == "st" and args.components is not None:
        raise ValueError("--components is for --method mt only")
    if not str(args.out).endswith(".npz"):
        raise ValueError(f"--out must end with .npz, got {args.out!r}")
    rng = check_random_state(args.seed, "--seed")
    if args.domain is not None:
        domain_from_option(args.domain, FactoredDomain)  # a bad --domain before reading the data
    data = Transitions.load(args.data)
    domain = domain_from_option(args.domain, FactoredDomain, data=data, path=args.data)
    template: MTFactors | STFactors = (
        MTFactors(domain, n_gibbs_samples=args.gibbs_samples, max_iter=args.max_iter,
                  extra_features=args.extra_features, prior=args.prior) if args.method == "mt"
        else STFactors(domain, extra_features=args.extra_features, prior=args.prior))
    with parameters_named(MODEL_OPTIONS):
        family = template.family
    if family == "categorical":
        if args.ridge is not None:
            raise ValueError("--ridge is for Gaussian factors; this domain's factors are categorical: use --alpha")
        grid: dict[str, list[Any]] = {"alpha": [2.0 if args.alpha is None else args.alpha]}
    else:
        if args.alpha is not None:
            raise ValueError("--alpha is for categorical factors; this domain's factors are real: use --ridge")
        grid = {"ridge": [0.1 if args.ridge is None else args.ridge]}
    if args.method == "mt":
        grid = {"n_components": [4 if args.components is None else args.components], **grid}
    if args.select:
        grid = {name: list(values) for name, values in default_grid(args.method, family).items()}
    with parameters_named(MODEL_OPTIONS):  # every hyperparameter (with the data's domain) before any long fit
        for values in itertools.product(*grid.values()):
            template.set_params(**dict(zip(grid, values, strict=True))).check_params()
    summary = {"method": args.method, "family": family, "data": args.data, "n_samples": data.n_samples,
               "seed": args.seed, "extra_features": bool(args.extra_features)}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ConvergenceWarning)
        model = select_model(data, template, random_state=rng, grid=grid)
    best = max(model.selection_, key=lambda record: record["validation_log_likelihood"])
    n_validation = data.n_samples - int(round(2 / 3 * data.n_samples))
    held_out = best["validation_log_likelihood"]
    if args.select:
        summary["selection"] = model.selection_
    chosen = model.selected_
    model.save(args.out)
    summary.update({
        "components": int(chosen["n_components"]) if "n_components" in chosen else None,
        **({"alpha": float(chosen["alpha"]), "prior": args.prior} if family == "categorical"
           else {"ridge": float(chosen["ridge"])}),
        "held_out_log_likelihood": float(held_out),
        "held_out_log_likelihood_per_transition": float(held_out) / n_validation,
        "held_out_transitions": int(n_validation),
        "held_out": "validation third of select_model's split" if args.select else
                    "fit on a random 2/3, scored on the other 1/3, then refit on all",
    })
    if isinstance(model, MTFactors):  # args.method == "mt"
        summary.update({"analytic_iterations": int(model.analytic_n_iter_), "iterations": int(model.n_iter_),
                        "converged": bool(model.converged_),
                        "convergence_warnings": sum(issubclass(w.category, ConvergenceWarning) for w in caught)})
    else:
        summary["n_models"] = {str(length): int(keys.shape[0]) for length, keys in model.keys_.items()}
    summary["fit_seconds"] = float(model.fit_seconds_)
    summary["seconds"] = time.perf_counter() - start
    summary["out"] = args.out
    print(json.dumps(summary, default=lambda value: value.item() if isinstance(value, np.generic) else str(value)))
