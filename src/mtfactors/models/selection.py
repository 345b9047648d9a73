"""Model selection by holdout (Sec. 4.3): 2/3 train, 1/3 validation."""

from __future__ import annotations

import itertools
import time
import warnings
from collections.abc import Mapping, Sequence
from typing import Any

from sklearn.exceptions import ConvergenceWarning

from .._validation import RandomState, check_int, check_random_state
from ..data import Transitions
from ..domain import FactoredDomain
from .mt_factors import MTFactors, most_frequent_assignment
from .rows import preprocessing_store, shared_preprocessing
from .st_factors import STFactors

#: The paper's grid (Sec. 4.3).
PAPER_GRID = {"mt": {"n_components": (2, 4, 6), "ridge": (1.0, 0.1, 0.01)}, "st": {"ridge": (1.0, 0.1, 0.01)}}
#: The grid of the categorical family: the paper's C, and the Dirichlet concentration in place of the ridge.
CATEGORICAL_GRID = {"mt": {"n_components": (2, 4, 6), "alpha": (0.5, 2.0, 8.0)}, "st": {"alpha": (0.5, 2.0, 8.0)}}


def default_grid(method: str, family: str) -> dict[str, tuple[Any, ...]]:
    """The holdout grid of ``method`` ("mt" or "st") for a factor ``family`` ("gaussian": :data:`PAPER_GRID`,
    "categorical": :data:`CATEGORICAL_GRID`)."""
    return dict((CATEGORICAL_GRID if family == "categorical" else PAPER_GRID)[method])

_METHODS: dict[str, type[MTFactors] | type[STFactors]] = {"mt": MTFactors, "st": STFactors}


def select_model(transitions: Transitions, method: str | STFactors | MTFactors, random_state: RandomState = None, *,
                 grid: Mapping[str, Sequence[Any]] | None = None, domain: FactoredDomain | None = None,
                 train_fraction: float = 2 / 3, types_from: MTFactors | None = None, n_jobs: int = 1,
                 **fixed: Any) -> STFactors | MTFactors:
    """Choose hyperparameters by held-out log-likelihood, then refit on all data.

    Parameters
    ----------
    transitions : Transitions
    method : {"mt", "st"}, or an MTFactors or STFactors
        The model: by name, or a template whose other hyperparameters every
        fit takes (its ``domain`` when ``domain`` is not given; its
        ``random_state`` is replaced by the selection's streams).
    random_state : None, int or numpy.random.Generator
        Seeds the split and every fit.
    grid : dict {name: sequence of values}, optional
        The values to try (every combination); by default the paper's for
        the Gaussian family, ``C in {2, 4, 6}``, ``lambda in {1, 0.1, 0.01}``
        for MT, ``lambda`` alone for ST, and for the categorical family
        ``alpha in {0.5, 2, 8}`` in place of ``lambda`` (:func:`default_grid`).
    domain : optional
        Passed to the model.
    train_fraction : float, default 2/3
    types_from : MTFactors, optional
        Beyond the paper, for MT-factors: the holdout and the types come
        from this template instead (for instance the same model without the
        extra features, whose holdout finds the types where the richer
        model's prefers fewer): its grid point with the best validation
        log-likelihood is refitted on all ``transitions``, and the returned
        model is ``method``'s template with the same chosen values fitted on
        all ``transitions`` from those types (``initial_types``: the refit's
        most frequent type sample, :func:`most_frequent_assignment`). Its
        ``domain`` and ``random_state`` are not used: the selection's are.
    n_jobs : int, default 1
        Grid points fitted and scored at once, in threads (the compiled
        kernels and the linear algebra run without Python's lock; the BLAS
        then runs one thread per fit). The result does not depend on it.
    **fixed
        Other hyperparameters passed unchanged to every fit (e.g.
        ``n_gibbs_samples``).

    Returns
    -------
    model : STFactors or MTFactors
        Refitted on all ``transitions`` with the best values. Its
        ``selection_`` attribute records, for every grid point, the values,
        the total validation log-likelihood and the seconds taken, and
        ``selected_`` the chosen values. With ``types_from``: the holdout's
        records are ``types_from``'s, and ``types_model_`` is its refit, whose
        types the model started from.

    Raises
    ------
    ValueError, TypeError
        For an unknown method, an empty or unknown grid entry, ``types_from``
        that is not an MTFactors or with a method other than MT-factors, or
        bad data (checked for every grid point, and with ``types_from`` for
        both templates, before the first fit: hyperparameters, data whose
        features would overflow float64, memory), or ``n_jobs < 1``.
    """
    template: dict[str, Any] = {}
    if isinstance(method, (MTFactors, STFactors)):
        template = method.get_params()
        method = "mt" if isinstance(method, MTFactors) else "st"
        template_domain = template.pop("domain")
        domain = template_domain if domain is None else domain
        template.pop("random_state", None)
    elif not isinstance(method, str) or method not in _METHODS:
        raise ValueError(f"method must be one of {sorted(_METHODS)} or an MTFactors or STFactors, got {method!r}")
    if not isinstance(transitions, Transitions):
        raise TypeError(f"transitions must be a mtfactors.Transitions, got {type(transitions).__name__}")
    cls = _METHODS[method]
    n_jobs = check_int(n_jobs, "n_jobs", minimum=1)
    types_template = _types_template(types_from, method)
    grid = dict(default_grid(method, cls(domain, **template).family) if grid is None else grid)
    user_fixed = fixed
    fixed = {**{name: value for name, value in template.items() if name not in grid}, **user_fixed}
    if not grid:
        raise ValueError("grid must name at least one hyperparameter")
    allowed = set(cls().get_params()) - {"domain", "random_state"}
    for name, values in grid.items():
        if name not in allowed:
            raise ValueError(f"grid: {name!r} is not a hyperparameter of {cls.__name__} (one of {sorted(allowed)})")
        if isinstance(values, (str, bytes)) or len(values) == 0:
            raise ValueError(f"grid[{name!r}] must be a non-empty sequence, got {values!r}")
    names = list(grid)
    # The holdout's model: the method's, or (types_from) the one the types come from.
    holdout, holdout_fixed = cls, fixed
    if types_template is not None:
        holdout = MTFactors
        holdout_fixed = {**{name: value for name, value in types_template.items() if name not in grid}, **user_fixed}
    # Every grid point's hyperparameters, the data's scale and the memory, before the first fit.
    for values in itertools.product(*(grid[name] for name in names)):
        point = dict(zip(names, values, strict=True))
        cls(domain, **fixed, **point).check_params(transitions)
        if types_template is not None:
            holdout(domain, **holdout_fixed, **point).check_params(transitions)
    rng = check_random_state(random_state)
    train, validation = transitions.split(train_fraction, rng)
    seeds = rng.integers(2**31, size=2)
    if method == "mt":
        fixed = dict(fixed, random_state=int(seeds[0]))
        holdout_fixed = dict(holdout_fixed, random_state=int(seeds[0]))
    points = [dict(zip(names, values, strict=True)) for values in itertools.product(*(grid[name] for name in names))]

    def score(params):
        start = time.perf_counter()
        model = holdout(domain, **holdout_fixed, **params).fit(train)
        value = float(model.log_likelihood(validation).sum())
        return {**params, "validation_log_likelihood": value, "seconds": time.perf_counter() - start}

    with shared_preprocessing():  # every fit and score reuses the rows of train, validation and all
        with warnings.catch_warnings():  # here, not in the threads: the filters are the process's
            warnings.simplefilter("ignore", ConvergenceWarning)
            records = _each_point(score, points, n_jobs)
        best = max(records, key=lambda record: record["validation_log_likelihood"])
        chosen = {name: best[name] for name in names}
        if method == "mt":
            fixed = dict(fixed, random_state=int(seeds[1]))
        types_model: MTFactors | None = None
        if types_template is not None:
            types_model = MTFactors(domain, **{**holdout_fixed, "random_state": int(seeds[1]), **chosen})
            types_model.fit(transitions)
            fixed = dict(fixed, initial_types=most_frequent_assignment(types_model.assignments_))
        model = cls(domain, **fixed, **chosen).fit(transitions)
    model.selection_ = records
    model.selected_ = chosen
    if types_model is not None:
        model.types_model_ = types_model  # type: ignore[union-attr]
    return model


def _each_point(score, points, n_jobs):
    """``[score(point) for point in points]``, in ``n_jobs`` threads sharing this thread's preprocessing."""
    if n_jobs == 1 or len(points) == 1:
        return [score(point) for point in points]
    from concurrent.futures import ThreadPoolExecutor

    from threadpoolctl import threadpool_limits

    store = preprocessing_store()

    def run(point):
        with shared_preprocessing(store):
            return score(point)

    with threadpool_limits(limits=1), ThreadPoolExecutor(min(n_jobs, len(points))) as pool:
        return list(pool.map(run, points))


def _types_template(types_from, method):
    """``types_from``'s hyperparameters (without domain and random_state), or None; checked."""
    if types_from is None:
        return None
    if not isinstance(types_from, MTFactors):
        raise TypeError(f"types_from must be an MTFactors (or None), got {type(types_from).__name__}")
    if method != "mt":
        raise ValueError(f"types_from needs MT-factors as the method, got {method!r}")
    params = types_from.get_params()
    params.pop("random_state", None)
    params.pop("domain")  # the selection's domain serves both
    if params.get("initial_types") is not None:
        raise ValueError("types_from must not have initial_types: its types come from its own holdout")
    return params

