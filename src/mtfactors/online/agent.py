"""The online loop: gather episodes, fit the model and the Q-function, plan, repeat (beyond the paper).

The paper learns its models from uniform transitions drawn all over the
state space (Sec. 5.4). Here the agent gathers its data itself, round after
round, from the domain's initial state:

* **round 0**: ``initial_random_episodes`` episodes of the random policy;
* **round r >= 1**: fit the transition model (a copy of the ``model``
  template: MT- or ST-factors, fixed or selected by holdout over
  ``model_grid``) on every transition gathered so far; fit the Q-function of
  the agent alone on that model's no-interaction agent model (a copy of the
  ``q_function`` template, Fitted-Q, Sec. 5.2); run ``episodes_per_round``
  episodes of the lookahead policy (``lookahead``, with its exploration
  bonus) on the true domain, all in one batch, and append all their
  transitions (the terminal step included, nothing after an episode's end).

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
``"model"``, ``"fitted-q"``; ``"evaluate"`` and ``"q-start"`` at round 0 for
every round), never by what ran before in the process, so a run resumed after
a kill gives the same curve as an uninterrupted one, and the same seed the
same curve.

Warm starts: MT-factors with a fixed number of types (``n_components`` not in
``model_grid``) starts each round's EM from the previous round's most
frequent type assignment (``MTFactors(initial_types=...)``); under selection
over ``n_components`` every grid point starts afresh (the previous types may
have another C). :class:`~mtfactors.planning.FittedQ` has no way to start
from a previous Q-function, and the agent-alone model changes with every
round's data, so the Q-function is refitted every round.

With ``out``, the run is a resumable directory (:mod:`mtfactors.online.store`).
"""

from __future__ import annotations

import time
import warnings
import zlib
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from .._params import Parameters, clone
from .._progress import progress_bar
from .._validation import RandomState, StrPath, check_int, check_memory, check_random_state
from ..data import Transitions
from ..domain import Domain
from ..envs import resolve_domain
from ..models import MTFactors, STFactors, default_grid, most_frequent_assignment, select_model, type_recovery
from ..planning import FittedQ, LookaheadSettings, RandomPolicy, evaluate
from .report import write_outputs
from .store import FORMAT_VERSION, RUN_FORMAT, RoundStore

__all__ = ["OnlineAgent", "learn", "round_seed"]

#: What the agent records as its ``method`` for each model class.
_METHOD_OF: dict[type, str] = {MTFactors: "mt", STFactors: "st"}


def round_seed(seed: int, round_index: int, purpose: str) -> np.random.SeedSequence:
    """The ``SeedSequence`` of one random stream of the online loop, keyed by ``(seed, round, purpose)``.

    ``purpose`` (``"gather"``, ``"model"``, ``"fitted-q"``, ``"evaluate"``)
    enters through its CRC-32, the same in every process; the constant key
    ``"mtfactors.agent"`` (the loop's first module name, kept so that a seed
    gives the streams it always gave) keeps these streams apart from the
    experiment's (:func:`mtfactors.experiments.grid.job_seed`).
    """
    seed = check_int(seed, "seed", minimum=0)
    round_index = check_int(round_index, "round_index", minimum=0)
    return np.random.SeedSequence([seed, zlib.crc32(b"mtfactors.agent"), round_index, zlib.crc32(purpose.encode())])


class OnlineAgent(Parameters):
    """The online loop: gather episodes, fit the model and the Q-function, plan, repeat (see the module).

    The model, the Q-function and the lookahead are given as templates, as
    scikit-learn's meta-estimators take theirs: every round fits a fresh copy
    of each (:func:`mtfactors._params.clone`), so one setting has one home,
    the class it belongs to, and is checked there.

    Parameters
    ----------
    domain : Domain, optional
        The task (all of :class:`mtfactors.domain.Domain`); by default the
        model template's ``domain``, else the paper's lake.
    model : MTFactors or STFactors, optional
        The transition model's template (unfitted); ``MTFactors()`` by
        default. Every learning round fits a copy with the agent's domain and
        the round's random stream (MT with a fixed C: warm-started from the
        previous round's types).
    model_grid : dict {name: values} or "paper", optional
        Hyperparameters of the model chosen every round by holdout over these
        values (:func:`~mtfactors.models.select_model`, the paper's 2/3-1/3
        split), the others the template's; ``"paper"`` is the paper's grid
        (:func:`~mtfactors.models.default_grid`: C in {2, 4, 6} for MT, lambda
        in {1, 0.1, 0.01}; for categorical factors alpha in {0.5, 2, 8}). None (default): the template as it is.
    q_function : FittedQ, optional
        The Q-function's template; ``FittedQ()`` (the paper's settings,
        footnote 5) by default. Every round fits a copy with the round's
        random stream and ``n_jobs``.
    lookahead : LookaheadSettings, optional
        The gathering episodes' lookahead (depth, rollouts, common random
        numbers, noise scale, and the exploration bonus with its weight; a
        bonus without ``bonus_beta`` takes the domain's ``bonus_weights``);
        ``LookaheadSettings()`` (the paper's) by default. The evaluation
        episodes plan with the same settings without the bonus.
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
    n_jobs : int, optional
        Threads of Fitted-Q (the results do not depend on it); by default the
        template's ``n_jobs``.
    random_state : None, int or numpy.random.Generator
        The seed of every stream (:func:`round_seed`). A Generator or None
        gives a seed drawn from it (or from fresh entropy); a run with
        ``out`` needs an int, so that the same call resumes.

    Attributes
    ----------
    curve_ : list of dict
        A record per round (the columns of
        :data:`~mtfactors.online.CURVE_COLUMNS` and more: ``selection``,
        ``types``, ``bonus``...).
    transitions_ : Transitions
        Every transition gathered (rounds 0..R).
    seed_ : int
    rounds_run_, rounds_loaded_ : list of int
        The rounds computed by this call and those read from ``out``.
    model_, q_function_ : the last round's model and Q-function computed by
        this call (None when it computed no learning round).
    seconds_ : float
    """

    def __init__(self, domain: Domain | None = None, *, model: MTFactors | STFactors | None = None,
                 model_grid: Mapping[str, Sequence[Any]] | str | None = None, q_function: FittedQ | None = None,
                 lookahead: LookaheadSettings | None = None, rounds: int = 5, episodes_per_round: int = 10,
                 initial_random_episodes: int = 10, eval_episodes: int = 20, max_steps: int | None = None,
                 n_jobs: int | None = None, random_state: RandomState = None) -> None:
        self.domain = domain
        self.model = model
        self.model_grid = model_grid
        self.q_function = q_function
        self.lookahead = lookahead
        self.rounds = rounds
        self.episodes_per_round = episodes_per_round
        self.initial_random_episodes = initial_random_episodes
        self.eval_episodes = eval_episodes
        self.max_steps = max_steps
        self.n_jobs = n_jobs
        self.random_state = random_state

    # ------------------------------------------------------------ checking
    def check_params(self, *, resumable: bool = False) -> dict[str, Any]:
        """Check every setting before any work and return the run's JSON-ready configuration.

        The templates are checked by their own classes (``check_params`` of
        the model at every grid point and of Fitted-Q; the lookahead's
        settings when they were made, and its bonus weight on the domain).
        The configuration holds everything that changes the results but the
        number of rounds (a run can be extended) and ``n_jobs``. With
        ``resumable`` (a run with ``out``) the random state must be an int.

        Raises
        ------
        ValueError, TypeError
            Naming the parameter.
        """
        model, q_function, lookahead = self._templates()
        if type(model) not in _METHOD_OF:
            raise TypeError(f"model must be an MTFactors or STFactors (a template), got {type(model).__name__}")
        method = _METHOD_OF[type(model)]
        domain = self._domain(model)
        check_int(self.rounds, "rounds", minimum=0)
        episodes = check_int(self.episodes_per_round, "episodes_per_round", minimum=1)
        initial = check_int(self.initial_random_episodes, "initial_random_episodes", minimum=1)
        evaluations = check_int(self.eval_episodes, "eval_episodes", minimum=1)
        max_steps = (check_int(self.max_steps, "max_steps", minimum=1) if self.max_steps is not None
                     else int(getattr(domain, "max_steps", 200)))
        grid = self._grid(method)
        fixed = {name: value for name, value in model.get_params().items()
                 if name not in grid and name not in ("domain", "random_state")}
        for point in _grid_points(grid) or [{}]:
            clone(model, domain=domain, **point).check_params()
        if not isinstance(q_function, FittedQ):
            raise TypeError(f"q_function must be a FittedQ (a template), got {type(q_function).__name__}")
        fitted_q = {name: value for name, value in q_function.check_params().items()
                    if name not in ("n_jobs", "random_state")}
        if not isinstance(lookahead, LookaheadSettings):
            raise TypeError(f"lookahead must be a LookaheadSettings, got {type(lookahead).__name__}")
        if self.n_jobs is not None:
            check_int(self.n_jobs, "n_jobs", minimum=1)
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
        return _plain({
            "format": RUN_FORMAT, "version": FORMAT_VERSION,
            "domain": config() if callable(config) else type(domain).__name__,
            "method": method, "episodes_per_round": episodes, "initial_random_episodes": initial,
            "eval_episodes": evaluations, "max_steps": max_steps,
            "model": {"fixed": fixed, "grid": grid}, "fitted_q": fitted_q,
            "lookahead": lookahead.resolved(domain).to_config(), "seed": seed,
        })

    def _templates(self):
        """The model's, Fitted-Q's and the lookahead's templates: those given, else the defaults."""
        return (MTFactors() if self.model is None else self.model, FittedQ() if self.q_function is None else
                self.q_function, LookaheadSettings() if self.lookahead is None else self.lookahead)

    def _domain(self, model):
        """The task: ``domain``, else the model template's, else the paper's lake."""
        return resolve_domain(self.domain if self.domain is not None else model.domain, Domain)

    def _grid(self, method):
        grid = self.model_grid
        if grid is None:
            return {}
        if isinstance(grid, str):
            if grid != "paper":
                raise ValueError(f"model_grid must be a dict {{name: values}}, 'paper' or None, got {grid!r}")
            template = self._templates()[0]
            family = clone(template, domain=self._domain(template)).family
            return {name: list(values) for name, values in default_grid(method, family).items()}
        if not isinstance(grid, Mapping):
            raise TypeError(f"model_grid must be a dict {{name: values}}, 'paper' or None, got {type(grid).__name__}")
        out = {}
        for name, values in grid.items():
            if isinstance(values, np.ndarray):
                values = values.tolist()
            if isinstance(values, (str, bytes)) or not isinstance(values, Sequence) or len(values) == 0:
                raise ValueError(f"model_grid[{name!r}] must be a non-empty sequence of values, got {values!r}")
            out[name] = list(values)
        return out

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
            The run directory (:mod:`mtfactors.online.store`): created, or
            resumed when it holds a run of this configuration.
        progress : bool
            A tqdm progress bar over the rounds (on stderr).
        callback : callable, optional
            Called with each round's record once it is finished (and saved).

        Raises
        ------
        ValueError, TypeError
            For a bad setting, or ``out`` of another configuration, not a run
            directory, or locked by another run: before any work.
        OSError
            When a file cannot be written; the rounds saved before are kept.
        """
        if callback is not None and not callable(callback):
            raise TypeError(f"callback must be callable(record), got {type(callback).__name__}")
        config = self.check_params(resumable=out is not None)
        domain = self._domain(self._templates()[0])
        start = time.perf_counter()
        self.seed_ = config["seed"]
        self.model_: Any = None
        self.q_function_: Any = None
        self.rounds_run_: list[int] = []
        self.rounds_loaded_: list[int] = []
        store = RoundStore(out, config) if out is not None else None
        try:
            records: list[dict[str, Any]] = []
            parts: list[Transitions] = []
            if store is not None:
                for record, part in store.load_rounds(int(self.rounds), domain):
                    records.append(record)
                    parts.append(part)
                    self.rounds_loaded_.append(record["round"])
            bar = progress_bar(int(self.rounds) + 1, progress, f"learn {config['method']}", "round",
                               initial=len(records))
            try:
                for round_index in range(len(records), int(self.rounds) + 1):
                    previous = records[-1] if records else None
                    record, part, arrays = self._round(round_index, config, domain, parts, bar, previous)
                    if store is not None:
                        store.save_round(round_index, record, part, arrays)
                    records.append(record)
                    parts.append(part)
                    self.rounds_run_.append(round_index)
                    if store is not None:
                        write_outputs(store.path, config, records)
                    bar.update(1)
                    bar.set_postfix(steps=record["steps"], gathered=record["gathered_steps"],
                                    success=f"{record['success']:.0%}", phase="done")
                    if callback is not None:
                        callback(record)
            finally:
                bar.close()
            if store is not None and not self.rounds_run_:
                write_outputs(store.path, config, records)  # e.g. fewer rounds asked than there are
        finally:
            if store is not None:
                store.close()
        self.curve_ = records
        self.transitions_ = Transitions.concatenate(parts)
        self.seconds_ = time.perf_counter() - start
        return self

    def _round(self, round_index, config, domain, parts, bar, previous=None):
        """One round: (record, its gathered Transitions, its arrays for the round file); ``previous``: the
        record of the round before (its types warm-start MT-factors with a fixed number of types)."""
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
            evaluation_policy, gathering_policy = self._learn(round_index, config, domain, parts, bar, previous,
                                                              record, arrays)
            n_gather = config["episodes_per_round"]
        bar.set_postfix(round=round_index, phase="evaluate")
        evaluation = evaluate(evaluation_policy, n_episodes=config["eval_episodes"], max_steps=config["max_steps"],
                              random_state=_rng(config, 0, "evaluate"), domain=domain)
        bar.set_postfix(round=round_index, phase="gather")
        gathered = evaluate(gathering_policy, n_episodes=n_gather, max_steps=config["max_steps"],
                            random_state=_rng(config, round_index, "gather"), domain=domain, keep_transitions=True)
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

    def _learn(self, round_index, config, domain, parts, bar, previous, record, arrays):
        """A learning round's model, Q-function and policies: (evaluation policy, gathering policy); fills in the
        round's ``record`` and ``arrays`` on the way."""
        start = time.perf_counter()
        bar.set_postfix(round=round_index, phase="model")
        data = Transitions.concatenate(parts)
        warm = previous.get("types") if previous is not None else None
        model = self._fit_model(config, data, domain, _rng(config, round_index, "model"), initial_types=warm)
        record["fit_seconds"] = time.perf_counter() - start
        selection = getattr(model, "selection_", None)  # the holdout scores of the grid (timing left out)
        categorical = model.family == "categorical"
        record.update(model=config["method"], ridge=None if categorical else float(model.ridge),
                      alpha=float(model.alpha) if categorical else None, selection=None if selection is None else
                      [{k: v for k, v in point.items() if k != "seconds"} for point in selection])
        if isinstance(model, MTFactors):
            types = most_frequent_assignment(model.assignments_)
            arrays["assignments"] = np.asarray(model.assignments_, dtype=np.int64)
            true = getattr(domain, "object_types", None)
            record.update(n_components=int(model.n_components), converged=bool(model.converged_),
                          types=types.tolist(), types_ari=None if true is None else type_recovery(types, true))
        bar.set_postfix(round=round_index, phase="fitted-q")
        q_start = time.perf_counter()
        template = self._templates()[1]
        threads = template.n_jobs if self.n_jobs is None else self.n_jobs
        q_function = clone(template, n_jobs=threads, random_state=_rng(config, round_index, "fitted-q"))
        q_function.fit(model, domain=domain)
        record["fqi_seconds"] = time.perf_counter() - q_start
        initial = domain.sample_initial(_rng(config, 0, "q-start"))
        record.update(fqi_min_samples_leaf=int(q_function.min_samples_leaf_),
                      q_start=float(np.max(q_function.q_values(np.asarray(initial)[0]))))
        settings = LookaheadSettings(**config["lookahead"])
        evaluation_policy = gathering_policy = settings.without_bonus().build(model, q_function, domain)
        if settings.bonus is not None:
            gathering_policy = settings.build(model, q_function, domain)
            record.update(bonus=settings.bonus, bonus_beta=settings.bonus_beta)
        self.model_, self.q_function_ = model, q_function
        return evaluation_policy, gathering_policy

    def _fit_model(self, config, data, domain, rng, initial_types=None):
        """The round's model: selected over the configuration's grid by holdout, or the template fitted; MT-factors
        with a fixed number of types starts its EM from ``initial_types`` (the previous round's) when given."""
        from sklearn.exceptions import ConvergenceWarning

        template = self._templates()[0]
        grid = config["model"]["grid"]
        with warnings.catch_warnings():  # a model that did not converge is recorded (converged), not warned about
            warnings.simplefilter("ignore", ConvergenceWarning)
            if grid:
                return select_model(data, clone(template, domain=domain), random_state=rng, grid=grid)
            if isinstance(template, MTFactors):
                warm = {} if initial_types is None else {"initial_types": np.asarray(initial_types, dtype=np.int64)}
                return clone(template, domain=domain, random_state=rng, **warm).fit(data)
            return clone(template, domain=domain).fit(data)


def learn(domain: Domain | None = None, *, out: StrPath | None = None, progress: bool = False,
          callback: Callable[[dict[str, Any]], object] | None = None, **params: Any) -> OnlineAgent:
    """``OnlineAgent(domain, **params).run(out, progress=progress, callback=callback)``: the online loop in one call.

    ``params`` are :class:`OnlineAgent`'s (``model``, ``q_function``,
    ``lookahead``, ``rounds``, ..., ``random_state``). Returns the agent, its
    curve in ``curve_``.
    """
    return OnlineAgent(domain, **params).run(out, progress=progress, callback=callback)


def _rng(config, round_index, purpose):
    return np.random.default_rng(round_seed(config["seed"], round_index, purpose))


def _grid_points(grid):
    import itertools

    return [dict(zip(grid, values, strict=True)) for values in itertools.product(*grid.values())] if grid else []


def _plain(value):
    """``value`` as plain JSON types (tuples and arrays as lists, numpy scalars as Python ones)."""
    if isinstance(value, Mapping):
        return {key: _plain(item) for key, item in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_plain(item) for item in value]
    if isinstance(value, np.generic):
        return value.item()
    return value
