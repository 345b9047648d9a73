"""An online MT-factors agent that gathers its own data (beyond the paper; issue 14).

The paper learns its models from uniform transitions drawn all over the
state space (Sec. 5.4). Here the agent gathers its data itself, round after
round, from the domain's initial state:

* **round 0**: ``initial_random_episodes`` episodes of the random policy;
* **round r >= 1**: fit the transition model (MT- or ST-factors, selected over
  the paper's grid by holdout, or with fixed ``n_components`` / ``ridge``) on
  every transition gathered so far; fit the Q-function of the agent alone on
  that model's no-interaction agent model (Fitted-Q, Sec. 5.2); run
  ``episodes_per_round`` episodes of the lookahead policy on the true domain,
  all in one batch, and append all their transitions (the terminal step
  included, nothing after an episode's end).

Every round (round 0 included) also runs ``eval_episodes`` **evaluation
episodes** of its policy with :func:`mtfactors.planning.evaluate`, the
function of the uniform-data experiment, so the curve is comparable with it:
from the initial state, the policy *without* exploration bonus, the true
discounted return and success. They are separate from the gathering episodes:
their transitions are not kept and their steps are not counted as the
agent's environment steps (they measure the policy, as a test set does).
The evaluation episodes of every round are the same ones (initial states, the
domain's noise and the policy's own streams are keyed by the seed alone, not
by the round), so that the differences between rounds, and between runs of
one seed, are those of the policies, not of the draw of the episodes.

A round's ``steps`` is the number of environment steps gathered *before* it,
i.e. the size of the training data of its model (0 for the random round):
the x-axis of the curve and the counterpart of the training size of the
uniform-data experiment.

Randomness: every stream of a round is its own ``SeedSequence`` keyed by
``(seed, round, purpose)`` (:func:`round_seed`; purposes ``"gather"``,
``"model"``, ``"fitted-q"``; ``"evaluate"`` at round 0 for every round), never
by what ran before in the process, so a run resumed after a kill gives the
same curve as an uninterrupted one, and the same seed the same curve.

Warm starts: MT-factors with a fixed number of types (``n_components``)
starts each round's EM from the previous round's most frequent type
assignment (``MTFactors(initial_types=...)``); under selection over the
grid every grid point starts afresh (the previous types may have another C).
:class:`~mtfactors.planning.FittedQ` has no way to start from a previous
Q-function, and the agent-alone model changes with every round's data, so the
Q-function is refitted every round.

With ``out``, the run is a resumable directory (like ``mtfactors reproduce``'s):

* ``config.json``: the configuration (everything that changes the results,
  but the number of rounds: a run can be extended), written at the start;
  a directory of another configuration is refused with the differences;
* ``rounds/round-XXX.npz``: each finished round, written atomically (a
  temporary file, then a rename) as soon as it ends: the round's gathered
  transitions (the data so far is rounds ``0..r`` concatenated) and its
  record (JSON metadata; never pickle). Running again loads the finished
  rounds and runs the rest; a damaged round file is moved aside to
  ``.corrupt`` and its round runs again;
* ``curve.csv``, ``curve.png``, ``report.md``: rewritten (atomically) after
  every round;
* ``.lock``: held while a run writes the directory; a second run refuses.
"""

from __future__ import annotations

import csv
import inspect
import io
import itertools
import json
import os
import sys
import time
import warnings
import zlib
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ._validation import RandomState, StrPath, check_float, check_int, check_memory, check_random_state
from .data import Transitions, atomic_savez, atomic_write, atomic_write_text, load_npz
from .domain import Domain, EvaluationDomain, resolve_domain
from .planning.evaluate import evaluate

__all__ = ["BONUSES", "CURVE_COLUMNS", "METHODS", "OnlineAgent", "learn", "load_run", "plot_curves", "round_seed",
           "run_episodes"]

#: The transition models the agent can learn.
METHODS = ("mt", "st")
#: The exploration bonuses of the lookahead (None: none).
BONUSES = (None, "count", "variance")
#: The columns of ``curve.csv``, in order.
CURVE_COLUMNS = (
    "round", "steps", "episodes", "value", "value_std", "success", "mean_length",
    "gathered_steps", "gathered_episodes", "gather_value", "gather_success",
    "model", "n_components", "ridge", "converged", "types_ari", "fqi_min_samples_leaf", "q_start",
    "seconds", "fit_seconds", "fqi_seconds", "evaluate_seconds", "gather_seconds",
)

RUN_FORMAT = "mtfactors.online-run"
ROUND_FORMAT = "mtfactors.online-round"
FORMAT_VERSION = 1
CONFIG_FILE = "config.json"
ROUNDS_DIR = "rounds"
_TEMPORARY = "tmp*.tmp"  # data.atomic_write's temporary files
_PAPER_GRID = {"n_components": (2, 4, 6), "ridge": (1.0, 0.1, 0.01)}  # models.PAPER_GRID, by name


def round_seed(seed: int, round_index: int, purpose: str) -> np.random.SeedSequence:
    """The ``SeedSequence`` of one random stream of the online loop, keyed by ``(seed, round, purpose)``.

    ``purpose`` (``"gather"``, ``"model"``, ``"fitted-q"``, ``"evaluate"``)
    enters through its CRC-32, the same in every process; the constant key
    ``"mtfactors.agent"`` keeps these streams apart from the experiment's
    (:func:`mtfactors.experiments.grid.job_seed`).
    """
    seed = check_int(seed, "seed", minimum=0)
    round_index = check_int(round_index, "round_index", minimum=0)
    return np.random.SeedSequence([seed, zlib.crc32(b"mtfactors.agent"), round_index, zlib.crc32(purpose.encode())])


# ----------------------------------------------------------------- episodes
def run_episodes(policy: Any, n_episodes: int = 1, max_steps: int = 200, random_state: RandomState = None,
                 domain: EvaluationDomain | None = None) -> dict[str, Any]:
    """Run ``n_episodes`` episodes of ``policy`` on the true domain, all in one batch, and keep their transitions.

    The episodes are those of :func:`mtfactors.planning.evaluate` with the
    same arguments (the same per-episode streams: initial state, the
    domain's noise, the policy's randomness), so the returns, successes and
    lengths equal ``evaluate``'s; in addition every transition is kept.

    Parameters
    ----------
    policy : object with ``act(states, rngs) -> actions``
    n_episodes : int, default 1
    max_steps : int, default 200
        An episode ends at a terminal state or after this many steps.
    random_state : None, int or numpy.random.Generator
    domain : EvaluationDomain, optional
        The true environment; by default the policy's ``domain``, else the lake.

    Returns
    -------
    dict
        ``transitions`` (:class:`~mtfactors.data.Transitions`: every step of
        every episode, episode after episode, the terminal step included and
        nothing after it; with the domain's ``object_types`` and config where
        it has them), ``episode`` (int array: the episode of each transition),
        ``returns``, ``success``, ``lengths`` (per episode), ``value``,
        ``success_rate``, ``mean_length``, ``n_episodes``, ``max_steps``,
        ``seconds``.
    """
    return evaluate(policy, n_episodes=n_episodes, max_steps=max_steps, random_state=random_state, domain=domain,
                    keep_transitions=True)


# -------------------------------------------------------------------- agent
class OnlineAgent:
    """The online loop: gather episodes, fit the model and the Q-function, plan, repeat (see the module).

    Parameters
    ----------
    domain : Domain, optional
        The task (all of :class:`mtfactors.domain.Domain`); the paper's lake by default.
    method : {"mt", "st"}, default "mt"
        The transition model: MT-factors or ST-factors.
    rounds : int, default 5
        Learning rounds after the random round 0 (0: the random round only).
    episodes_per_round : int, default 10
        Episodes of the lookahead policy gathered per learning round.
    initial_random_episodes : int, default 10
        Episodes of the random policy of round 0.
    eval_episodes : int, default 20
        Evaluation episodes of every round's policy (not gathered, not counted as steps).
    max_steps : int, optional
        Episode length before truncation, for gathering and evaluation; by
        default the domain's ``max_steps`` (200 for the lake), else 200.
    bonus : {None, "count", "variance"}, default None
        Exploration bonus of the gathering episodes' lookahead
        (``LookaheadPolicy(..., bonus=, bonus_beta=)``); the evaluation
        episodes plan without it. Passed only when set: it needs a
        ``LookaheadPolicy`` that has it.
    bonus_beta : float, default 0.0
        Weight of the bonus; must be 0 without a bonus.
    n_components : int, optional
        MT-factors' number of types C; None chooses it by holdout over the
        paper's grid (2, 4, 6). For ``method="mt"`` only.
    ridge : float, optional
        The ridge lambda; None chooses it by holdout over the paper's grid
        (1, 0.1, 0.01), jointly with C when both are None.
    n_gibbs_samples, max_iter, n_init : int, default 10, 30, 3
        MT-factors' Gibbs samples per E-step, Gibbs EM iterations at most and
        random starts of the analytic phase.
    fqi_samples : int, default 500_000
        Fitted-Q's transitions of the agent alone (footnote 5; 5000 makes a
        small run small).
    fqi_iterations, fqi_estimators : int, default 40, 15
    fqi_min_samples_leaf : int or sequence of int, default (1, 2, 5, 10, 20, 50)
        A leaf size, or a grid chosen from by holdout (see FittedQ).
    fqi_frozen_iterations : int, default 0
    fqi_backend : {"numba", "sklearn"}, default "numba"
    depth, n_rollouts : int, default 5, 4
        The lookahead (Sec. 5.2).
    common_random_numbers : bool, default False
    noise_scale : float, default 1.0
        Beyond the paper, as in :class:`~mtfactors.planning.LookaheadPolicy`.
    n_jobs : int, optional
        Threads of Fitted-Q (the results do not depend on it).
    random_state : None, int or numpy.random.Generator
        The seed of every stream (:func:`round_seed`). A Generator or None
        gives a seed drawn from it (or from fresh entropy); a run with
        ``out`` needs an int, so that the same call resumes.

    Attributes
    ----------
    curve_ : list of dict
        A record per round (the columns of :data:`CURVE_COLUMNS` and more:
        ``selection``, ``types``, ``bonus``...).
    transitions_ : Transitions
        Every transition gathered (rounds 0..R).
    seed_ : int
    rounds_run_, rounds_loaded_ : list of int
        The rounds computed by this call and those read from ``out``.
    model_, q_function_ : the last round's model and Q-function computed by
        this call (None when it computed no learning round).
    seconds_ : float
    """

    def __init__(self, domain: Domain | None = None, *, method: str = "mt", rounds: int = 5,
                 episodes_per_round: int = 10, initial_random_episodes: int = 10, eval_episodes: int = 20,
                 max_steps: int | None = None, bonus: str | None = None, bonus_beta: float = 0.0,
                 n_components: int | None = None, ridge: float | None = None, n_gibbs_samples: int = 10,
                 max_iter: int = 30, n_init: int = 3, fqi_samples: int = 500_000, fqi_iterations: int = 40,
                 fqi_estimators: int = 15, fqi_min_samples_leaf: int | Sequence[int] = (1, 2, 5, 10, 20, 50),
                 fqi_frozen_iterations: int = 0, fqi_backend: str = "numba", depth: int = 5, n_rollouts: int = 4,
                 common_random_numbers: bool = False, noise_scale: float = 1.0, n_jobs: int | None = None,
                 random_state: RandomState = None) -> None:
        self.domain = domain
        self.method = method
        self.rounds = rounds
        self.episodes_per_round = episodes_per_round
        self.initial_random_episodes = initial_random_episodes
        self.eval_episodes = eval_episodes
        self.max_steps = max_steps
        self.bonus = bonus
        self.bonus_beta = bonus_beta
        self.n_components = n_components
        self.ridge = ridge
        self.n_gibbs_samples = n_gibbs_samples
        self.max_iter = max_iter
        self.n_init = n_init
        self.fqi_samples = fqi_samples
        self.fqi_iterations = fqi_iterations
        self.fqi_estimators = fqi_estimators
        self.fqi_min_samples_leaf = fqi_min_samples_leaf
        self.fqi_frozen_iterations = fqi_frozen_iterations
        self.fqi_backend = fqi_backend
        self.depth = depth
        self.n_rollouts = n_rollouts
        self.common_random_numbers = common_random_numbers
        self.noise_scale = noise_scale
        self.n_jobs = n_jobs
        self.random_state = random_state

    def get_params(self, deep: bool = False) -> dict[str, Any]:
        """The constructor arguments (scikit-learn's convention)."""
        return {name: getattr(self, name) for name in inspect.signature(type(self).__init__).parameters
                if name != "self"}

    def __repr__(self) -> str:
        shown = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items() if k != "domain")
        return f"OnlineAgent({shown})"

    # ------------------------------------------------------------ checking
    def configuration(self, *, resumable: bool = False) -> dict[str, Any]:
        """Check every hyperparameter (before any work) and return the run's JSON-ready configuration.

        Everything that changes the results is in it, but the number of
        rounds (a run can be extended) and ``n_jobs``. With ``resumable``
        (a run with ``out``) the random state must be an int.

        Raises
        ------
        ValueError, TypeError
            Naming the parameter.
        """
        from .models import MTFactors, STFactors
        from .planning import FittedQ

        domain = resolve_domain(self.domain, Domain)
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        check_int(self.rounds, "rounds", minimum=0)
        episodes = check_int(self.episodes_per_round, "episodes_per_round", minimum=1)
        initial = check_int(self.initial_random_episodes, "initial_random_episodes", minimum=1)
        evaluations = check_int(self.eval_episodes, "eval_episodes", minimum=1)
        max_steps = (check_int(self.max_steps, "max_steps", minimum=1) if self.max_steps is not None
                     else int(getattr(domain, "max_steps", 200)))
        if self.bonus not in BONUSES:
            raise ValueError(f"bonus must be one of {BONUSES}, got {self.bonus!r}")
        beta = check_float(self.bonus_beta, "bonus_beta", minimum=0.0)
        if self.bonus is None and beta != 0.0:
            raise ValueError(f"bonus_beta={beta:g} needs a bonus ('count' or 'variance'); without one it must be 0")
        model = self._model_configuration(domain, MTFactors, STFactors)
        fitted_q: dict[str, Any] = {
            "n_samples": check_int(self.fqi_samples, "fqi_samples", minimum=2),
            "n_iterations": check_int(self.fqi_iterations, "fqi_iterations", minimum=1),
            "n_estimators": check_int(self.fqi_estimators, "fqi_estimators", minimum=1),
            "n_frozen_iterations": check_int(self.fqi_frozen_iterations, "fqi_frozen_iterations", minimum=0),
            "backend": self.fqi_backend,
        }
        try:  # the leaf sizes and the backend; FittedQ's messages name its own parameters
            leaves = FittedQ(**fitted_q, min_samples_leaf=self.fqi_min_samples_leaf)._check_hyperparameters()
        except (TypeError, ValueError) as error:
            raise type(error)(f"fqi_{error}") from None
        fitted_q["min_samples_leaf"] = list(leaves)
        if self.n_jobs is not None:
            check_int(self.n_jobs, "n_jobs", minimum=1)
        if not isinstance(self.common_random_numbers, (bool, np.bool_)):
            raise TypeError(f"common_random_numbers must be True or False, got {self.common_random_numbers!r}")
        lookahead = {"depth": check_int(self.depth, "depth", minimum=0),
                     "n_rollouts": check_int(self.n_rollouts, "n_rollouts", minimum=1),
                     "common_random_numbers": bool(self.common_random_numbers),
                     "noise_scale": check_float(self.noise_scale, "noise_scale", minimum=0.0)}
        seed = self._seed(resumable)
        n_factors, factor_dim = int(domain.n_factors), int(domain.factor_dim)
        most = max(episodes, initial, evaluations)
        check_memory(8 * most * (3 * max_steps + 2) * n_factors * factor_dim,
                     f"{most} episodes x max_steps={max_steps} in one batch", "run fewer episodes per round")
        total = (initial + int(self.rounds) * episodes) * max_steps  # every step of every episode, at most
        check_memory(16 * total * n_factors * factor_dim,
                     f"rounds={self.rounds} x episodes_per_round={episodes} x max_steps={max_steps} (up to {total} "
                     "transitions kept)", "run fewer rounds or episodes")
        config = getattr(domain, "to_config", None)
        return {
            "format": RUN_FORMAT, "version": FORMAT_VERSION,
            "domain": config() if callable(config) else type(domain).__name__,
            "method": self.method, "episodes_per_round": episodes, "initial_random_episodes": initial,
            "eval_episodes": evaluations, "max_steps": max_steps, "bonus": self.bonus, "bonus_beta": beta,
            "model": model, "fitted_q": fitted_q, "lookahead": lookahead, "seed": seed,
        }

    def _model_configuration(self, domain, mt_class, st_class):
        """The model's settings: fixed values, the grid of the values to select, and every grid point checked."""
        if self.method == "st" and self.n_components is not None:
            raise ValueError("n_components is for method='mt' only (ST-factors has no types)")
        fixed: dict[str, Any] = {}
        grid: dict[str, list[Any]] = {}
        names = ("n_components", "ridge") if self.method == "mt" else ("ridge",)
        for name in names:
            value = getattr(self, name)
            if value is None:
                grid[name] = list(_PAPER_GRID[name])
            elif name == "ridge":
                fixed[name] = check_float(value, "ridge", minimum=0.0)
            else:
                fixed[name] = check_int(value, name, minimum=1)
        if self.method == "mt":
            fixed.update(n_gibbs_samples=check_int(self.n_gibbs_samples, "n_gibbs_samples", minimum=1),
                         max_iter=check_int(self.max_iter, "max_iter", minimum=1),
                         n_init=check_int(self.n_init, "n_init", minimum=1))
        cls = mt_class if self.method == "mt" else st_class
        points = [dict(zip(grid, values, strict=True)) for values in itertools.product(*grid.values())]
        for point in points:
            cls(domain, **fixed, **point)._check_hyperparameters()
        return {"fixed": fixed, "grid": grid}

    def _seed(self, resumable):
        state = self.random_state
        if resumable and (isinstance(state, bool) or not isinstance(state, (int, np.integer))):
            raise ValueError(f"a run with out=... needs an int random_state (its seed, so that the same call "
                             f"resumes), got {type(state).__name__}")
        if isinstance(state, (int, np.integer)) and not isinstance(state, bool):
            return check_int(state, "random_state", minimum=0)
        if state is None:
            return int(np.random.SeedSequence().generate_state(1, np.uint64)[0] >> np.uint64(1))
        rng = check_random_state(state)
        return int(rng.integers(2**63 - 1))

    # ----------------------------------------------------------------- run
    def run(self, out: StrPath | None = None, *, progress: bool = False,
            callback: Callable[[dict[str, Any]], object] | None = None) -> OnlineAgent:
        """Run (or, with ``out``, resume or extend) the online loop. Returns self.

        Parameters
        ----------
        out : str or path, optional
            The run directory (see the module): created, or resumed when it
            holds a run of this configuration.
        progress : bool
            A tqdm progress bar over the rounds (on stderr).
        callback : callable, optional
            Called with each round's record once it is finished (and saved).

        Raises
        ------
        ValueError, TypeError
            For a bad hyperparameter, or ``out`` of another configuration, not
            a run directory, or locked by another run: before any work.
        OSError
            When a file cannot be written; the rounds saved before are kept.
        """
        if callback is not None and not callable(callback):
            raise TypeError(f"callback must be callable(record), got {type(callback).__name__}")
        config = self.configuration(resumable=out is not None)
        domain = resolve_domain(self.domain, Domain)
        start = time.perf_counter()
        self.seed_ = config["seed"]
        self.model_: Any = None
        self.q_function_: Any = None
        self.rounds_run_: list[int] = []
        self.rounds_loaded_: list[int] = []
        directory = _RunDirectory(out, config) if out is not None else None
        try:
            records: list[dict[str, Any]] = []
            parts: list[Transitions] = []
            if directory is not None:
                for record, part in directory.load_rounds(int(self.rounds), domain):
                    records.append(record)
                    parts.append(part)
                    self.rounds_loaded_.append(record["round"])
            bar = _progress(int(self.rounds) + 1, len(records), progress, f"learn {config['method']}")
            try:
                for round_index in range(len(records), int(self.rounds) + 1):
                    previous = records[-1] if records else None
                    record, part, arrays = self._round(round_index, config, domain, parts, bar, previous)
                    if directory is not None:
                        directory.save_round(round_index, record, part, arrays)
                    records.append(record)
                    parts.append(part)
                    self.rounds_run_.append(round_index)
                    if directory is not None:
                        write_outputs(directory.path, config, records)
                    bar.update(1)
                    bar.set_postfix(steps=record["steps_after"], success=f"{record['success']:.0%}", phase="done")
                    if callback is not None:
                        callback(record)
            finally:
                bar.close()
            if directory is not None and not self.rounds_run_:
                write_outputs(directory.path, config, records)  # e.g. fewer rounds asked than there are
        finally:
            if directory is not None:
                directory.close()
        self.curve_ = records
        self.transitions_ = Transitions.concatenate(parts)
        self.seconds_ = time.perf_counter() - start
        return self

    def _round(self, round_index, config, domain, parts, bar, previous=None):
        """One round: (record, its gathered Transitions, its arrays for the round file); ``previous``: the
        record of the round before (its types warm-start MT-factors with a fixed number of types)."""
        from .models import most_frequent_assignment
        from .planning import FittedQ, LookaheadPolicy, RandomPolicy, evaluate

        seed = config["seed"]

        def rng(purpose, index=round_index):
            return np.random.default_rng(round_seed(seed, index, purpose))

        start = time.perf_counter()
        steps = int(sum(part.n_samples for part in parts))
        record: dict[str, Any] = {"round": round_index, "steps": steps, "model": "random", "n_components": None,
                                  "ridge": None, "converged": None, "types_ari": None, "fqi_min_samples_leaf": None,
                                  "q_start": None, "selection": None, "types": None, "fit_seconds": 0.0,
                                  "fqi_seconds": 0.0, "bonus": None, "bonus_beta": 0.0}
        arrays: dict[str, np.ndarray] = {}
        if round_index == 0:
            evaluation_policy = gathering_policy = RandomPolicy(domain)
            n_gather = config["initial_random_episodes"]
        else:
            bar.set_postfix(round=round_index, phase="model")
            data = Transitions.concatenate(parts)
            warm = previous.get("types") if previous is not None else None
            model = _fit_model(config, data, domain, rng("model"), initial_types=warm)
            record["fit_seconds"] = time.perf_counter() - start
            selection = getattr(model, "selection_", None)  # the holdout scores of the grid (timing left out)
            record.update(model=config["method"], ridge=float(model.ridge), selection=None if selection is None else
                          [{k: v for k, v in point.items() if k != "seconds"} for point in selection])
            if config["method"] == "mt":
                types = most_frequent_assignment(model.assignments_)
                arrays["assignments"] = np.asarray(model.assignments_, dtype=np.int64)
                record.update(n_components=int(model.n_components), converged=bool(model.converged_),
                              types=types.tolist(), types_ari=_types_ari(domain, types))
            bar.set_postfix(round=round_index, phase="fitted-q")
            q_start = time.perf_counter()
            fq = config["fitted_q"]
            q_function = FittedQ(
                n_samples=fq["n_samples"], n_iterations=fq["n_iterations"], n_estimators=fq["n_estimators"],
                min_samples_leaf=tuple(fq["min_samples_leaf"]), n_frozen_iterations=fq["n_frozen_iterations"],
                backend=fq["backend"], n_jobs=self.n_jobs, random_state=rng("fitted-q"),
            ).fit(model, domain=domain)
            record["fqi_seconds"] = time.perf_counter() - q_start
            initial = domain.sample_initial(rng("q-start", 0))
            record.update(fqi_min_samples_leaf=int(q_function.min_samples_leaf_),
                          q_start=float(np.max(q_function.q_values(np.asarray(initial)[0]))))
            look = config["lookahead"]
            settings: dict[str, Any] = {"depth": look["depth"], "n_rollouts": look["n_rollouts"], "domain": domain,
                                        "common_random_numbers": look["common_random_numbers"],
                                        "noise_scale": look["noise_scale"]}
            evaluation_policy = gathering_policy = LookaheadPolicy(model, q_function, **settings)
            if config["bonus"] is not None:  # only then: a LookaheadPolicy without a bonus has no such arguments
                gathering_policy = LookaheadPolicy(model, q_function, **settings, bonus=config["bonus"],
                                                   bonus_beta=config["bonus_beta"])
                record.update(bonus=config["bonus"], bonus_beta=config["bonus_beta"])
            n_gather = config["episodes_per_round"]
            self.model_, self.q_function_ = model, q_function
        bar.set_postfix(round=round_index, phase="evaluate")
        evaluation = evaluate(evaluation_policy, n_episodes=config["eval_episodes"], max_steps=config["max_steps"],
                              random_state=rng("evaluate", 0), domain=domain)
        bar.set_postfix(round=round_index, phase="gather")
        gathered = run_episodes(gathering_policy, n_gather, config["max_steps"], rng("gather"), domain)
        part = gathered["transitions"]
        record.update(
            episodes=int(config["initial_random_episodes"] + (round_index - 1) * config["episodes_per_round"]
                         if round_index else 0),
            value=evaluation["value"], value_std=float(np.std(evaluation["returns"])),
            success=evaluation["success_rate"], mean_length=evaluation["mean_length"],
            gathered_steps=int(part.n_samples), gathered_episodes=int(n_gather), steps_after=steps + part.n_samples,
            gather_value=gathered["value"], gather_success=gathered["success_rate"],
            gather_mean_length=gathered["mean_length"],
            evaluate_seconds=float(evaluation["seconds"]), gather_seconds=float(gathered["seconds"]),
        )
        arrays.update(episode=gathered["episode"], gather_returns=gathered["returns"],
                      gather_success=gathered["success"], gather_lengths=gathered["lengths"],
                      eval_returns=np.asarray(evaluation["returns"]), eval_success=np.asarray(evaluation["success"]),
                      eval_lengths=np.asarray(evaluation["lengths"]))
        record["seconds"] = time.perf_counter() - start
        return record, part, arrays


def learn(domain: Domain | None = None, *, out: StrPath | None = None, progress: bool = False,
          callback: Callable[[dict[str, Any]], object] | None = None, **params: Any) -> OnlineAgent:
    """``OnlineAgent(domain, **params).run(out, progress=progress, callback=callback)``: the online loop in one call.

    ``params`` are :class:`OnlineAgent`'s (``method``, ``rounds``,
    ``episodes_per_round``, ..., ``random_state``). Returns the agent, its
    curve in ``curve_``.
    """
    return OnlineAgent(domain, **params).run(out, progress=progress, callback=callback)



def _fit_model(config, data, domain, rng, initial_types=None):
    """The round's model: selected over the configuration's grid by holdout, or fitted with fixed values;
    MT-factors with a fixed number of types starts its EM from ``initial_types`` (the previous round's) when
    given (under selection every grid point starts afresh: the previous types may have another C)."""
    from sklearn.exceptions import ConvergenceWarning

    from .models import MTFactors, STFactors, select_model

    settings = config["model"]
    fixed = dict(settings["fixed"])
    with warnings.catch_warnings():  # a model that did not converge is recorded (converged), not warned about
        warnings.simplefilter("ignore", ConvergenceWarning)
        if settings["grid"]:
            return select_model(data, config["method"], random_state=rng, grid=settings["grid"], domain=domain,
                                **fixed)
        if config["method"] == "mt":
            warm = {} if initial_types is None else {"initial_types": np.asarray(initial_types, dtype=np.int64)}
            return MTFactors(domain, **fixed, **warm, random_state=rng).fit(data)
        return STFactors(domain, **fixed).fit(data)


def _types_ari(domain, types):
    """Adjusted Rand index of the objects' types against the domain's true types (None without them)."""
    true = getattr(domain, "object_types", None)
    if true is None:
        return None
    from sklearn.metrics import adjusted_rand_score

    return float(adjusted_rand_score(np.asarray(true)[1:], types))


def _progress(total, initial, enabled, description):
    if not enabled:
        from .planning._util import progress_bar

        return progress_bar(total, False, description, "round")
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, desc=description, unit="round", file=sys.stderr, dynamic_ncols=True)


# ---------------------------------------------------------- run directory
class _RunDirectory:
    """``out``: its ``config.json``, the round files and the lock (see the module)."""

    def __init__(self, path: StrPath, config: dict[str, Any]) -> None:
        from .experiments import store

        self.path = Path(path)
        self.config = config
        self.rounds_path = self.path / ROUNDS_DIR
        from .experiments.config import config_digest

        self.digest = config_digest(config)
        config_path = self.path / CONFIG_FILE
        if self.path.exists() and not self.path.is_dir():
            raise ValueError(f"{self.path}: exists and is not a directory")
        if self.path.is_dir() and not config_path.exists() and any(
                entry.name != store.LOCK_FILE for entry in self.path.iterdir()):
            raise ValueError(f"{self.path}: not empty and not a learn run (no {CONFIG_FILE}); use a new directory")
        self.path.mkdir(parents=True, exist_ok=True)
        self._lock: Any = store._Lock(self.path)  # the lock of reproduce's run directories
        try:
            self._lock.acquire()
        except store.RunLockedError as error:
            self._lock = None
            holder = "pid unknown" if error.pid is None else f"pid {error.pid}"
            raise ValueError(f"another run ({holder}) is writing {self.path}; wait for it or use another "
                             "directory") from None
        try:
            if config_path.exists():
                try:
                    stored = json.loads(config_path.read_text(encoding="utf-8"))["config"]
                except (OSError, ValueError, KeyError, TypeError) as error:
                    raise ValueError(f"{config_path}: unreadable run configuration ({error}); use another "
                                     "directory") from error
                if stored != config:
                    differences = ", ".join(store._differences(stored, config)[:6])
                    raise ValueError(f"{self.path} holds a run with another configuration ({differences}); use "
                                     "another directory, or the same settings as that run")
            else:
                atomic_write_text(config_path, json.dumps(store._config_record(config), indent=2) + "\n")
            self.rounds_path.mkdir(exist_ok=True)
            for directory in (self.path, self.rounds_path):  # what a killed run's writes left
                for leftover in directory.glob(_TEMPORARY):
                    leftover.unlink(missing_ok=True)
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        lock, self._lock = self._lock, None
        if lock is not None:
            lock.release()

    def round_path(self, round_index: int) -> Path:
        return self.rounds_path / f"round-{round_index:03d}.npz"

    def load_rounds(self, rounds: int, domain: Any) -> list[tuple[dict[str, Any], Transitions]]:
        """The finished rounds ``0, 1, ...`` (up to ``rounds``) in order, up to the first missing or damaged one.

        A damaged (unreadable) round file is moved aside to ``.corrupt``; the
        rounds after it are run again (they depend on its data).
        """
        loaded: list[tuple[dict[str, Any], Transitions]] = []
        steps = 0
        for round_index in range(rounds + 1):
            path = self.round_path(round_index)
            if not path.exists():
                break
            try:
                meta, arrays = load_npz(path, ROUND_FORMAT, FORMAT_VERSION)
            except ValueError:
                aside, number = path.with_name(path.name + ".corrupt"), 1
                while aside.exists():
                    number += 1
                    aside = path.with_name(f"{path.name}.corrupt.{number}")
                os.replace(path, aside)
                break
            record, part = _read_round(path, meta, arrays, self.digest, round_index, steps, domain, self.config)
            steps += part.n_samples
            loaded.append((record, part))
        return loaded

    def save_round(self, round_index: int, record: dict[str, Any], part: Transitions,
                   arrays: Mapping[str, np.ndarray]) -> None:
        meta = {"format": ROUND_FORMAT, "version": FORMAT_VERSION, "config_digest": self.digest,
                "round": round_index, "record": record}
        atomic_savez(self.round_path(round_index), meta, {"states": part.states, "actions": part.actions,
                                                          "next_states": part.next_states, **arrays})


def _read_round(path, meta, arrays, digest, round_index, steps, domain, config):
    """A round file's record and transitions, checked against the run."""
    if meta.get("config_digest") != digest or meta.get("round") != round_index:
        raise ValueError(f"{path}: round {meta.get('round')!r} of another run (configuration digest "
                         f"{meta.get('config_digest')!r}, this run's {digest}); remove it to run the round again")
    record = meta.get("record")
    missing = [name for name in CURVE_COLUMNS + ("steps_after",) if not isinstance(record, dict) or name not in record]
    if missing:
        raise ValueError(f"{path}: invalid round record (missing {', '.join(missing[:5])})")
    for name in ("states", "actions", "next_states"):
        if name not in arrays:
            raise ValueError(f"{path}: missing array {name!r}")
    try:
        part = Transitions(arrays["states"], arrays["actions"], arrays["next_states"],
                           getattr(domain, "object_types", None), n_actions=int(domain.n_actions),
                           domain=config["domain"] if isinstance(config["domain"], dict) else None)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{path}: invalid transitions: {error}") from error
    if (part.n_factors, part.factor_dim) != (int(domain.n_factors), int(domain.factor_dim)):
        raise ValueError(f"{path}: states of {part.n_factors} factors of dimension {part.factor_dim}, the domain has "
                         f"{domain.n_factors} of dimension {domain.factor_dim}")
    if record["steps"] != steps or record["steps_after"] != steps + part.n_samples:
        raise ValueError(f"{path}: the record says {record['steps']} steps before the round and "
                         f"{record['steps_after']} after, the round files hold {steps} and {steps + part.n_samples}")
    return record, part


def load_run(path: StrPath) -> dict[str, Any]:
    """Read a run directory (no lock needed): ``{"config", "records", "transitions"}``.

    ``transitions`` are every transition of the finished rounds, in order
    (None when no round is finished); only the lake and the beads (the
    domains :func:`~mtfactors.domain.domain_from_config` rebuilds) can be read
    without their domain object.
    """
    from .domain import domain_from_config
    from .experiments.config import config_digest

    path = Path(path)
    config_path = path / CONFIG_FILE
    try:
        config = json.loads(config_path.read_text(encoding="utf-8"))["config"]
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise ValueError(f"{config_path}: not a learn run ({error})") from error
    if not isinstance(config, dict) or config.get("format") != RUN_FORMAT:
        raise ValueError(f"{config_path}: not a learn run (format {config.get('format')!r})")
    domain = domain_from_config(config["domain"], source=str(config_path))
    digest = config_digest(config)
    records, parts = [], []
    steps, round_index = 0, 0
    while (path / ROUNDS_DIR / f"round-{round_index:03d}.npz").exists():
        round_path = path / ROUNDS_DIR / f"round-{round_index:03d}.npz"
        meta, arrays = load_npz(round_path, ROUND_FORMAT, FORMAT_VERSION)
        record, part = _read_round(round_path, meta, arrays, digest, round_index, steps, domain, config)
        records.append(record)
        parts.append(part)
        steps += part.n_samples
        round_index += 1
    return {"config": config, "records": records,
            "transitions": Transitions.concatenate(parts) if parts else None}


# ----------------------------------------------------------------- outputs
def write_outputs(directory: StrPath, config: Mapping[str, Any], records: Sequence[Mapping[str, Any]]) -> list[str]:
    """Write ``curve.csv``, ``curve.png`` and ``report.md`` of a run into ``directory`` (atomically); their paths."""
    directory = Path(directory)
    label = run_label(config)
    files = [directory / "curve.csv", directory / "curve.png", directory / "report.md"]
    atomic_write_text(files[0], curve_csv(records))
    plot_curves({label: records}, files[1], title=f"online {label}")
    atomic_write_text(files[2], report_markdown(config, records))
    return [str(file) for file in files]


def run_label(config: Mapping[str, Any]) -> str:
    """A short name of a run: method, bonus and seed, e.g. ``"mt, bonus count 0.5, seed 0"``."""
    bonus = "no bonus" if config["bonus"] is None else f"bonus {config['bonus']} {config['bonus_beta']:g}"
    return f"{config['method']}, {bonus}, seed {config['seed']}"


def curve_csv(records: Sequence[Mapping[str, Any]]) -> str:
    """The text of ``curve.csv``: a row per round, the columns of :data:`CURVE_COLUMNS` (empty for None)."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(CURVE_COLUMNS)
    for record in records:
        writer.writerow(["" if record.get(name) is None else _cell(record[name]) for name in CURVE_COLUMNS])
    return buffer.getvalue()


def _cell(value):
    if isinstance(value, float):
        return repr(value)
    return value


def plot_curves(runs: Mapping[str, Sequence[Mapping[str, Any]] | StrPath], path: StrPath, *,
                title: str | None = None) -> None:
    """Success and value of the evaluation episodes against the environment steps, one line per run (PNG).

    Parameters
    ----------
    runs : dict {label: records or run directory}
        A run's records (``OnlineAgent.curve_``, ``load_run(...)["records"]``)
        or the path of its run directory.
    path : str or path
        The PNG, written atomically.
    title : str, optional
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not isinstance(runs, Mapping) or not runs:
        raise ValueError("runs must be a non-empty dict {label: records or run directory}")
    curves = {label: load_run(value)["records"] if isinstance(value, (str, os.PathLike)) else list(value)
              for label, value in runs.items()}
    figure, axes = plt.subplots(1, 2, figsize=(10.0, 3.6))
    try:
        for label, records in curves.items():
            steps = [record["steps"] for record in records]
            axes[0].plot(steps, [100 * record["success"] for record in records], marker="o", label=label)
            axes[1].plot(steps, [record["value"] for record in records], marker="o", label=label)
        for axis, name in zip(axes, ("success of the evaluation episodes (%)", "value of the evaluation episodes"),
                              strict=True):
            axis.set_xlabel("environment steps gathered")
            axis.set_ylabel(name)
            axis.grid(alpha=0.3)
        axes[1].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
        if title:
            figure.suptitle(title)
        atomic_write(os.fspath(path), lambda handle: figure.savefig(handle, format="png", dpi=110,
                                                                    bbox_inches="tight"))
    finally:
        plt.close(figure)


def report_markdown(config: Mapping[str, Any], records: Sequence[Mapping[str, Any]]) -> str:
    """The text of ``report.md``: the settings, the curve as a table, what the numbers mean."""
    model, fq, look = config["model"], config["fitted_q"], config["lookahead"]
    domain = config["domain"].get("domain") if isinstance(config["domain"], dict) else config["domain"]
    chosen = ", ".join(f"{k}={v}" for k, v in model["fixed"].items())
    selected = ", ".join(f"{k} in {v}" for k, v in model["grid"].items())
    total = sum(float(record["seconds"]) for record in records)
    lines = [
        f"# Online {config['method'].upper()}-factors agent: {run_label(config)}", "",
        f"Domain `{domain}`; round 0: {config['initial_random_episodes']} episodes of the random policy; every "
        f"later round: fit {config['method'].upper()}-factors on all the transitions so far"
        + (f" (selected by holdout over {selected}" + (f"; fixed {chosen})" if chosen else ")") if selected
           else f" ({chosen})")
        + f", Fitted-Q on its agent-alone model ({fq['n_samples']} samples, {fq['n_iterations']} iterations"
        f"{' + ' + str(fq['n_frozen_iterations']) + ' frozen' if fq['n_frozen_iterations'] else ''}, "
        f"{fq['n_estimators']} trees, leaf {fq['min_samples_leaf']}), then {config['episodes_per_round']} episodes "
        f"of the lookahead (depth {look['depth']}, {look['n_rollouts']} rollouts"
        + (", common random numbers" if look["common_random_numbers"] else "")
        + (f", noise scale {look['noise_scale']:g}" if look["noise_scale"] != 1.0 else "")
        + (f", exploration bonus {config['bonus']} with beta {config['bonus_beta']:g}" if config["bonus"] else "")
        + f") gathered and appended. Episodes of at most {config['max_steps']} steps.", "",
        f"Value and success: {config['eval_episodes']} evaluation episodes of each round's policy "
        "(`mtfactors.planning.evaluate`, without exploration bonus; the same episodes every round; their steps are "
        "not counted). *Steps*: environment steps gathered before the round (its model's training data). "
        f"{len(records)} rounds, {total:.1f} s in all.", "",
        "| round | steps | model | C | lambda | value | success | gathered steps | gather success | seconds |",
        "|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for record in records:
        lines.append(
            f"| {record['round']} | {record['steps']} | {record['model']} | {_text(record['n_components'])} | "
            f"{_text(record['ridge'])} | {record['value']:.3f} | {100 * record['success']:.0f}% | "
            f"{record['gathered_steps']} | {100 * record['gather_success']:.0f}% | {record['seconds']:.1f} |")
    lines += ["", "Files: `curve.csv` (every column), `curve.png`, `rounds/round-XXX.npz` (each round's transitions "
              "and record), `config.json`.", ""]
    return "\n".join(lines)


def _text(value):
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)
