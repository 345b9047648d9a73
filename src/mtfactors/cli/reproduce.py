"""``mtfactors reproduce``: the paper's experiment, resumable, local or on a Dask cluster."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import argparse


def _sizes(text: str) -> list[int]:
    import argparse

    try:
        return [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated ints such as 1000,2000, got {text!r}") from None


def add_parser(subparsers: argparse._SubParsersAction[Any]) -> None:
    from ..experiments.config import PRESETS

    parser = subparsers.add_parser(
        "reproduce",
        help="reproduce the paper's experiment (Figures 3-5) into a directory",
        description="Run the paper's experiment (Sec. 5.4): MT-factors, ST-factors, Plain Fitted-Q, Random and "
        "True-Model over training sizes and trials, and the co-assignment of Figure 5; write runs.csv, "
        "summary.csv, the figures and report.md into --out. Running the same command again resumes: each "
        "finished job is saved atomically, and a run stopped by a kill, a full disk or a failed write keeps the "
        "jobs finished before it; a larger --trials or more --sizes extend a finished run. One run at a time "
        "writes an --out (a lock): a second one refuses. A preset of your own names only what it changes "
        "(--show-preset prints one with every key).",
    )
    parser.add_argument("--preset", default="quick",
                        help=f"one of {', '.join(PRESETS)} or a path to a .toml preset (default quick)")
    parser.add_argument("--show-preset", metavar="NAME|FILE",
                        help="print the preset NAME (or the .toml FILE) resolved, every key named, as TOML, and stop: "
                        "a starting point to copy (default: none)")
    parser.add_argument("--out",
                        help="output directory (created; the same one resumes a run; locked while a run writes it; "
                        "default: none, required unless --show-preset)")
    parser.add_argument("--sizes", type=_sizes,
                        help="override the training sizes, e.g. 1000,2000 (default: the preset's grid.sizes)")
    parser.add_argument("--trials", type=int,
                        help="override the number of trials per size (default: the preset's grid.trials)")
    parser.add_argument("--episodes", type=int,
                        help="override the evaluation episodes per policy (default: the preset's evaluation.episodes)")
    parser.add_argument("--seed", type=int, help="override the preset's seed (default: the preset's seed)")
    parser.add_argument("--true-model-size", type=int,
                        help="override the size of the True-Model's Q-function data (default: the preset's "
                        "grid.true_model_size)")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int,
                       help="local worker processes (default: the number of CPUs; 1 runs in this process)")
    where.add_argument("--scheduler", metavar="ADDRESS",
                       help="run the jobs on a running Dask cluster, e.g. tcp://host:8786 (default: none, local "
                       "processes)")
    parser.add_argument("--domain", default="lake",
                        help="the task: lake (the paper's, default), beads (docs/own-domain.md) or herding "
                        "(docs/discrete.md); the paper's "
                        "claims in report.md are about the lake")
    parser.add_argument("--quiet", action="store_true", help="no progress bar and no line per finished job")
    parser.set_defaults(run=run)


#: The option that sets each setting of a reproduce run's configuration (the others come from the preset).
OPTIONS = {"grid.sizes": "--sizes", "grid.trials": "--trials", "evaluation.episodes": "--episodes", "seed": "--seed",
           "grid.true_model_size": "--true-model-size"}


def run(args: argparse.Namespace) -> None:
    from .._io import plural
    from .._rundir import OtherConfigurationError
    from ..envs import KNOWN_DOMAINS
    from ..experiments.config import preset_toml, resolve_config
    from ..experiments.reproduce import reproduce

    if getattr(KNOWN_DOMAINS.get(args.domain), "plays_opponents", False):
        raise ValueError(f"--domain {args.domain}: reproduce runs the paper's experiment (Fitted-Q on the agent "
                         "alone, the lookahead); a population of opponents is studied by python -m "
                         "benchmarks.poker (docs/poker.md)")
    if args.domain not in KNOWN_DOMAINS:  # every job rebuilds the domain from the config by its name
        raise ValueError(f"--domain: reproduce runs a domain its jobs can rebuild by name, one of "
                         f"{', '.join(sorted(KNOWN_DOMAINS))}; got {args.domain!r}")
    domain = KNOWN_DOMAINS[args.domain]()
    if args.show_preset is not None:
        print(preset_toml(resolve_config(args.show_preset, domain=domain)), end="")
        return
    if args.out is None:
        raise ValueError("--out is required (the run directory), unless --show-preset")
    config = resolve_config(args.preset, sizes=args.sizes, trials=args.trials, episodes=args.episodes, seed=args.seed,
                            true_model_size=args.true_model_size, domain=domain)
    try:
        summary = reproduce(config, args.out, workers=args.workers, scheduler=args.scheduler, quiet=args.quiet,
                            preset=args.preset)
    except OtherConfigurationError as error:
        raise ValueError(error.message(
            _option_of, "use another --out, or that run's settings (its config.json); a larger --trials or more "
            "--sizes extend it")) from None
    if args.quiet:
        print(f"{summary['out']}: {plural(summary['jobs'], 'job')} ({summary['ran']} run, {summary['skipped']} "
              f"already done) in {summary['seconds']:.1f} s")


def _option_of(setting: str) -> str:
    """How the command line sets a configuration's ``setting``: its option, else the preset's key."""
    if setting in OPTIONS:
        return OPTIONS[setting]
    if setting.split(".")[0] == "domain":
        return f"--domain ({setting})"
    return f"the preset's {setting}"
