"""The experiment's configuration: presets (TOML), their defaults and checks, and the resolved config.

A preset is a TOML file (the shipped ones in ``presets/``: ``quick``,
``paper``, ``beyond``, ``tiny``) of the sections of :data:`SECTIONS`; it names
only what differs from the defaults: every key it omits takes its default
(the paper's experiment, Sec. 5.2-5.4). :func:`resolve_config` fills in the
defaults, applies command-line overrides, checks every value and returns the
plain-JSON configuration that every job receives and every run directory
records (the resolved configuration: every key).

Each setting is checked by its home: the experiment's own (``grid``,
``evaluation``, ``selection``, ``types``) here; Fitted-Q's by
:meth:`~mtfactors.planning.FittedQ.check_params`, MT- and ST-factors' by
their ``check_params`` (every grid point of ``selection``), the lookahead's by
:class:`~mtfactors.planning.LookaheadSettings`. The same classes build the
jobs' estimators from the configuration (:func:`fitted_q_template`,
:func:`model_template`, :func:`lookahead_settings`).
"""

from __future__ import annotations

import itertools
import json
import os
import sys
from collections.abc import Callable, Iterable, Mapping
from importlib import resources
from pathlib import Path
from typing import Any

from .._validation import StrPath, check_bool, check_float, check_int, parameters_named
from ..domain import CollectingDomain
from ..envs import resolve_domain

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

PRESETS = ("quick", "paper", "beyond", "tiny")
METHODS = ("mt", "st", "plain-fqi")
BASELINES = ("random", "true-model")


def load_preset(preset: StrPath) -> dict[str, Any]:
    """Read a preset: a name in :data:`PRESETS` (shipped with the package) or a
    path to a ``.toml`` file of the same shape. Returns the raw dict."""
    if not isinstance(preset, (str, os.PathLike)):
        raise TypeError(
            f"preset must be a preset name {PRESETS} or a path to a .toml file, got {type(preset).__name__}"
        )
    if isinstance(preset, str) and preset in PRESETS:
        text = resources.files(__package__).joinpath("presets").joinpath(f"{preset}.toml").read_text(encoding="utf-8")
        source = f"preset {preset!r}"
    else:
        path = Path(preset)
        if path.suffix != ".toml" or not path.is_file():
            raise ValueError(
                f"preset must be one of {', '.join(PRESETS)} or an existing .toml file, got {str(preset)!r}"
            )
        text = path.read_text(encoding="utf-8")
        source = str(path)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ValueError(f"{source}: not valid TOML ({error})") from error


def _int(value, where, minimum):
    return check_int(value, where, minimum=minimum)


def _int_list(value, where, minimum):
    if not isinstance(value, list) or not value:
        raise ValueError(f"{where} must be a non-empty list of ints, got {value!r}")
    values = [_int(v, f"{where}[{i}]", minimum) for i, v in enumerate(value)]
    if len(set(values)) != len(values):
        raise ValueError(f"{where} must not repeat values, got {values}")
    return sorted(values)


def _float_list(value, where):
    if not isinstance(value, list) or not value:
        raise ValueError(f"{where} must be a non-empty list of numbers, got {value!r}")
    values = [check_float(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if len(set(values)) != len(values):
        raise ValueError(f"{where} must not repeat values, got {values}")
    return sorted(values, reverse=True)


def _choices(value, where, allowed):
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise ValueError(f"{where} must be a list of names from {list(allowed)}, got {value!r}")
    unknown = [v for v in value if v not in allowed]
    if unknown:
        raise ValueError(f"{where}: unknown {unknown}; expected names from {list(allowed)}")
    return [v for v in allowed if v in value]  # canonical order, no repeats


#: The experiment's own settings: section -> key -> (validator(value, where), default). The defaults are the
#: paper's experiment (Sec. 5.4, footnotes 5 and 6, Figure 5).
EXPERIMENT: dict[str, dict[str, tuple[Callable[[Any, str], Any], Any]]] = {
    "grid": {
        "sizes": (lambda v, w: _int_list(v, w, 2), [1000, 2000, 4000, 8000, 12000]),
        "trials": (lambda v, w: _int(v, w, 1), 10),
        "methods": (lambda v, w: _choices(v, w, METHODS), list(METHODS)),
        "baselines": (lambda v, w: _choices(v, w, BASELINES), list(BASELINES)),
        "true_model_size": (lambda v, w: _int(v, w, 2), 12000),
    },
    "evaluation": {
        "episodes": (lambda v, w: _int(v, w, 1), 100),
        "max_steps": (lambda v, w: _int(v, w, 1), 200),
    },
    "selection": {
        "n_components": (lambda v, w: _int_list(v, w, 1), [2, 4, 6]),
        "ridge": (_float_list, [1.0, 0.1, 0.01]),
    },
    "types": {
        "size": (lambda v, w: _int(v, w, 2), 8000),
        "runs": (lambda v, w: _int(v, w, 0), 100),
    },
}
#: The sections of the library's classes: section -> the keys a preset may set (the parameters of the same
#: names; their defaults are the classes' own).
ESTIMATORS: dict[str, tuple[str, ...]] = {
    "fitted_q": ("n_samples", "n_iterations", "n_estimators", "min_samples_leaf", "n_frozen_iterations", "backend"),
    "mt_factors": ("n_gibbs_samples", "max_iter", "n_init"),
    "lookahead": ("depth", "n_rollouts"),
}
#: Every section of a preset, in order, and its keys.
SECTIONS: dict[str, tuple[str, ...]] = {
    name: tuple(EXPERIMENT[name]) if name in EXPERIMENT else ESTIMATORS[name]
    for name in ("grid", "evaluation", "selection", "fitted_q", "mt_factors", "lookahead", "types")}
#: Options beyond the paper (``[beyond]``), checked by MT-factors and the lookahead's settings. Their
#: defaults are the classes' (the paper); the resolved configuration has the section only when one differs
#: from its default, so the paper's configuration, and the digest of its committed run, are the same with or
#: without the table.
#: ``extra_features``: ST-/MT-factors (and the agent model of Fitted-Q) use the domain's per-factor extra
#: features after the quadratic ones; ``shrink_to_pooled``: MT-factors' ridge prior of every type tuple centred
#: on the pooled model of its tuple length instead of 0 (ST-factors keeps the paper's prior);
#: ``common_random_numbers``: every lookahead compares the actions on the same noise; ``noise_scale``: the
#: lookahead's rollouts use the model's noise times this (0: its mean); ``select_types_without_extra_features``
#: (with ``extra_features``): MT-factors' holdout and types come from the same model without the extra features,
#: and the model with them is fitted from those types (``select_model(types_from=...)``).
BEYOND = ("extra_features", "shrink_to_pooled", "common_random_numbers", "noise_scale",
          "select_types_without_extra_features")


def _beyond_defaults():
    from ..models import MTFactors
    from ..planning import LookaheadSettings

    model, look = MTFactors(), LookaheadSettings()
    return {"extra_features": model.extra_features, "shrink_to_pooled": model.shrink_to_pooled,
            "common_random_numbers": look.common_random_numbers, "noise_scale": look.noise_scale,
            "select_types_without_extra_features": False}  # select_model's default: types_from=None


def beyond_options(config: Mapping[str, Any]) -> dict[str, Any]:
    """The options beyond the paper of a resolved configuration, defaults filled in."""
    return {**_beyond_defaults(), **config.get("beyond", {})}


def fitted_q_template(config: Mapping[str, Any]) -> Any:
    """The :class:`~mtfactors.planning.FittedQ` of a resolved configuration (unfitted; ``random_state`` and
    ``n_jobs`` are set by the job that fits it)."""
    from ..planning import FittedQ

    return FittedQ(**config["fitted_q"])


def model_template(config: Mapping[str, Any], method: str) -> Any:
    """The unfitted ``MTFactors`` (``method="mt"``) or ``STFactors`` (``"st"``) of a resolved configuration, with
    its ``[mt_factors]`` settings (MT) and options beyond the paper; the selection grid chooses the rest."""
    from ..models import MTFactors, STFactors

    options = beyond_options(config)
    if method == "mt":
        return MTFactors(**config["mt_factors"], extra_features=options["extra_features"],
                         shrink_to_pooled=options["shrink_to_pooled"])
    return STFactors(extra_features=options["extra_features"])


def types_template(config: Mapping[str, Any], method: str) -> Any:
    """The template MT-factors' holdout and types come from (``select_model(types_from=...)``): the ``mt``
    template without the extra features when ``[beyond] select_types_without_extra_features`` is on, else None
    (the holdout is the method's own)."""
    if method != "mt" or not beyond_options(config)["select_types_without_extra_features"]:
        return None
    return model_template(config, "mt").set_params(extra_features=False)


def lookahead_settings(config: Mapping[str, Any]) -> Any:
    """The :class:`~mtfactors.planning.LookaheadSettings` of a resolved configuration (``[lookahead]`` and the
    lookahead's options beyond the paper)."""
    from ..planning import LookaheadSettings

    options = beyond_options(config)
    return LookaheadSettings(**config["lookahead"], common_random_numbers=options["common_random_numbers"],
                             noise_scale=options["noise_scale"])


def selection_grid(config: Mapping[str, Any], method: str) -> dict[str, list[Any]]:
    """The holdout grid of ``method`` ("mt": C and lambda, "st": lambda) of a resolved configuration."""
    selection = config["selection"]
    if method == "mt":
        return {"n_components": selection["n_components"], "ridge": selection["ridge"]}
    return {"ridge": selection["ridge"]}


def default_preset() -> dict[str, Any]:
    """The preset of the defaults, every key named (what :func:`resolve_config` fills in for a missing key)."""
    from ..models import MTFactors
    from ..planning import FittedQ, LookaheadSettings

    estimators = {"fitted_q": FittedQ().get_params(), "mt_factors": MTFactors().get_params(),
                  "lookahead": LookaheadSettings().to_config()}
    preset: dict[str, Any] = {"seed": 0}
    for section, keys in SECTIONS.items():
        if section in EXPERIMENT:
            preset[section] = {key: default for key, (_, default) in EXPERIMENT[section].items()}
        else:
            preset[section] = {key: estimators[section][key] for key in keys}
    preset["fitted_q"]["min_samples_leaf"] = list(preset["fitted_q"]["min_samples_leaf"])
    return json.loads(json.dumps(preset))


def resolve_config(preset: StrPath | dict[str, Any], *, sizes: Iterable[int] | None = None, trials: int | None = None,
                   episodes: int | None = None, seed: int | None = None, true_model_size: int | None = None,
                   domain: CollectingDomain | None = None) -> dict[str, Any]:
    """The validated configuration of a run: a preset with the defaults filled in, the command line's
    overrides, plus the domain's constants.

    Parameters
    ----------
    preset : str, path or dict
        A name in :data:`PRESETS`, a ``.toml`` path, or an already loaded
        dict; it names only what differs from the defaults (:func:`default_preset`).
    sizes : list of int, optional
    trials, episodes, seed, true_model_size : int, optional
        Override the preset's ``grid.sizes``, ``grid.trials``,
        ``evaluation.episodes``, ``seed`` and ``grid.true_model_size``.
    domain : CollectingDomain, optional
        The lake with the paper's constants by default; its ``to_config()``
        becomes part of the configuration.

    Returns
    -------
    dict
        JSON-ready, every key of every section; the same dict for the same
        inputs (lists sorted).

    Raises
    ------
    ValueError, TypeError
        For an unknown section or key, or a bad value (naming ``section.key``).
    """
    raw = load_preset(preset) if not isinstance(preset, dict) else json.loads(json.dumps(preset))
    if not isinstance(raw, dict):
        raise TypeError(f"preset must describe a table, got {type(raw).__name__}")
    overrides: dict[tuple[str, str], Any] = {("grid", "sizes"): sizes, ("grid", "trials"): trials,
                                             ("evaluation", "episodes"): episodes,
                                             ("grid", "true_model_size"): true_model_size}
    for (section, key), value in overrides.items():
        if value is not None:
            raw.setdefault(section, {})[key] = list(value) if key == "sizes" else value
    if seed is not None:
        raw["seed"] = seed
    unknown = sorted(set(raw) - set(SECTIONS) - {"name", "seed", "beyond"})
    if unknown:
        raise ValueError(f"preset: unknown keys {unknown}; expected name, seed and sections "
                         f"{sorted(SECTIONS)} (and optionally [beyond])")
    name = raw.get("name", "custom")
    if not isinstance(name, str):
        raise TypeError(f"preset: name must be a string, got {name!r}")
    defaults = default_preset()
    tables: dict[str, dict[str, Any]] = {}
    for section, keys in {**SECTIONS, "beyond": BEYOND}.items():
        table = raw.get(section, {})
        if not isinstance(table, dict):
            raise ValueError(f"preset: [{section}] must be a table of some of the keys {sorted(keys)}, got {table!r}")
        extra = sorted(set(table) - set(keys))
        if extra:
            raise ValueError(f"preset [{section}]: unknown keys {extra}; expected some of {sorted(keys)} (a "
                             "key left out takes its default)")
        tables[section] = {**defaults.get(section, {}), **table}
    domain = resolve_domain(domain)
    config: dict[str, Any] = {"name": name, "seed": _int(raw.get("seed", 0), "seed", 0)}
    for section, checks in EXPERIMENT.items():
        config[section] = {key: check(tables[section][key], f"{section}.{key}") for key, (check, _) in checks.items()}
    config.update(_estimator_sections(tables))
    beyond = _beyond_section(tables["beyond"])
    if beyond is not None:
        config["beyond"] = beyond
    _check_selection(config, domain)
    config = {name: config[name] for name in ("name", "seed", *SECTIONS, *(["beyond"] if beyond else []))}
    if not config["grid"]["methods"] and not config["grid"]["baselines"]:
        raise ValueError("preset: grid.methods and grid.baselines are both empty: nothing to run")
    if not callable(getattr(domain, "to_config", None)):
        raise TypeError(f"domain must provide to_config() to be recorded with the run, got {type(domain).__name__}")
    config["domain"] = domain.to_config()
    return json.loads(json.dumps(config))  # plain JSON types only


def _estimator_sections(tables):
    """``[fitted_q]``, ``[mt_factors]``, ``[lookahead]``, each checked by its class (messages name ``section.key``;
    ``[mt_factors]`` with every point of the selection grid, :func:`_check_selection`)."""
    from ..planning import FittedQ, LookaheadSettings

    out = {}
    with parameters_named({key: f"fitted_q.{key}" for key in ESTIMATORS["fitted_q"]}):
        checked = FittedQ(**tables["fitted_q"]).check_params()
    out["fitted_q"] = {key: checked[key] for key in ESTIMATORS["fitted_q"]}
    out["fitted_q"]["min_samples_leaf"] = list(out["fitted_q"]["min_samples_leaf"])
    out["mt_factors"] = {key: tables["mt_factors"][key] for key in ESTIMATORS["mt_factors"]}
    with parameters_named({key: f"lookahead.{key}" for key in ESTIMATORS["lookahead"]}):
        look = LookaheadSettings(**tables["lookahead"])
    out["lookahead"] = {"depth": look.depth, "n_rollouts": look.n_rollouts}
    return out


def _beyond_section(table):
    """The ``[beyond]`` options checked by their classes, or None when every one is its default (the paper)."""
    from ..models import MTFactors
    from ..planning import LookaheadSettings

    defaults = _beyond_defaults()
    options = {key: table.get(key, defaults[key]) for key in BEYOND}
    with parameters_named({key: f"beyond.{key}" for key in BEYOND}):
        MTFactors(extra_features=options["extra_features"], shrink_to_pooled=options["shrink_to_pooled"]).check_params()
        look = LookaheadSettings(common_random_numbers=options["common_random_numbers"],
                                 noise_scale=options["noise_scale"])
        check_bool(options["select_types_without_extra_features"], "select_types_without_extra_features")
    if options["select_types_without_extra_features"] and not options["extra_features"]:
        raise ValueError("preset [beyond]: select_types_without_extra_features = true needs extra_features = true "
                         "(without them the holdout is already the model's own)")
    options.update(common_random_numbers=look.common_random_numbers, noise_scale=look.noise_scale)
    return options if options != defaults else None


def _check_selection(config, domain):
    """Every point of the selection grid, checked by MT- and ST-factors with the configuration's settings."""
    names = {**{key: f"selection.{key}" for key in EXPERIMENT["selection"]},
             **{key: f"mt_factors.{key}" for key in ESTIMATORS["mt_factors"]}}
    for method in ("mt", "st"):
        template = model_template(config, method)
        grid = selection_grid(config, method)
        for values in itertools.product(*grid.values()):
            point = dict(zip(grid, values, strict=True))
            with parameters_named(names):
                template.set_params(domain=domain, **point).check_params()


def preset_toml(config: Mapping[str, Any]) -> str:
    """A resolved configuration as a preset file (TOML) that every key is named in: a starting point to copy.

    The domain is not part of a preset (``--domain`` chooses it); every other value resolves back to
    ``config`` (``resolve_config(text) == config`` for the same domain)."""
    lines = ["# A preset of mtfactors reproduce, every key named (the resolved configuration). A preset of your",
             "# own needs only the keys it changes: each key left out takes its default, the paper's experiment.",
             f"name = {_toml_value(config['name'])}", f"seed = {_toml_value(config['seed'])}"]
    for section in (*SECTIONS, "beyond"):
        table = beyond_options(config) if section == "beyond" else config[section]
        lines += ["", f"[{section}]", *(f"{key} = {_toml_value(value)}" for key, value in table.items())]
    return "\n".join(lines) + "\n"


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string: the same escapes as JSON's
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(item) for item in value) + "]"
    raise TypeError(f"no TOML for {type(value).__name__} ({value!r})")

