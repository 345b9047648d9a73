"""The experiment's configuration: presets (TOML), their schema and checks, and the resolved config.

A preset is a TOML file (the shipped ones in ``presets/``: ``quick``,
``paper``, ``beyond``, ``tiny``); :func:`resolve_config` checks it against
the schema, applies command-line overrides and returns the plain-JSON
configuration that every job receives and every run directory records.
"""

from __future__ import annotations

import hashlib
import json
import numbers
import os
import sys
from collections.abc import Iterable, Mapping
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .._validation import StrPath, check_int
from ..domain import CollectingDomain, resolve_domain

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
        text = resources.files(__package__).joinpath("presets", f"{preset}.toml").read_text(encoding="utf-8")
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


def _positive_float(value, where):
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not np.isfinite(value) or value <= 0:
        raise ValueError(f"{where} must be a positive number, got {value!r}")
    return float(value)


def _int_list(value, where, minimum):
    if not isinstance(value, list) or not value:
        raise ValueError(f"{where} must be a non-empty list of ints, got {value!r}")
    values = [_int(v, f"{where}[{i}]", minimum) for i, v in enumerate(value)]
    if len(set(values)) != len(values):
        raise ValueError(f"{where} must not repeat values, got {values}")
    return sorted(values)


def _choices(value, where, allowed):
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise ValueError(f"{where} must be a list of names from {list(allowed)}, got {value!r}")
    unknown = [v for v in value if v not in allowed]
    if unknown:
        raise ValueError(f"{where}: unknown {unknown}; expected names from {list(allowed)}")
    return [v for v in allowed if v in value]  # canonical order, no repeats


def _choice(value, where, allowed):
    if not isinstance(value, str) or value not in allowed:
        raise ValueError(f"{where} must be one of {list(allowed)}, got {value!r}")
    return value


# section -> key -> validator(value, where)
_SCHEMA = {
    "grid": {
        "sizes": lambda v, w: _int_list(v, w, 2),
        "trials": lambda v, w: _int(v, w, 1),
        "methods": lambda v, w: _choices(v, w, METHODS),
        "baselines": lambda v, w: _choices(v, w, BASELINES),
        "true_model_size": lambda v, w: _int(v, w, 2),
    },
    "evaluation": {
        "episodes": lambda v, w: _int(v, w, 1),
        "max_steps": lambda v, w: _int(v, w, 1),
    },
    "selection": {
        "n_components": lambda v, w: _int_list(v, w, 1),
        "ridge": lambda v, w: sorted((_positive_float(x, f"{w}[{i}]") for i, x in enumerate(_nonempty(v, w))),
                                     reverse=True),
    },
    "fitted_q": {
        "n_samples": lambda v, w: _int(v, w, 2),
        "n_iterations": lambda v, w: _int(v, w, 1),
        "n_estimators": lambda v, w: _int(v, w, 1),
        "min_samples_leaf": lambda v, w: _int_list(v, w, 1),
        "n_frozen_iterations": lambda v, w: _int(v, w, 0),
        "backend": lambda v, w: _choice(v, w, ("numba", "sklearn")),
    },
    "mt_factors": {
        "n_gibbs_samples": lambda v, w: _int(v, w, 1),
        "max_iter": lambda v, w: _int(v, w, 1),
        "n_init": lambda v, w: _int(v, w, 1),
    },
    "lookahead": {
        "depth": lambda v, w: _int(v, w, 1),
        "n_rollouts": lambda v, w: _int(v, w, 1),
    },
    "types": {
        "size": lambda v, w: _int(v, w, 2),
        "runs": lambda v, w: _int(v, w, 0),
    },
}


def _bool(value, where):
    if not isinstance(value, bool):
        raise TypeError(f"{where} must be true or false, got {type(value).__name__} ({value!r})")
    return value


def _nonnegative_float(value, where):
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not np.isfinite(value) or value < 0:
        raise ValueError(f"{where} must be a number >= 0, got {value!r}")
    return float(value)


# Options beyond the paper: key -> (validator, default = the paper). A preset
# may hold a [beyond] table with any of them; the resolved configuration has
# the section only when one differs from its default, so the paper's
# configuration, and the digest of its committed run, are the same with or
# without the table.
BEYOND = {
    # ST- and MT-factors (and the agent model of Fitted-Q): the domain's
    # per-factor extra features after the quadratic ones (FeatureMap).
    "extra_features": (_bool, False),
    # MT-factors only: the ridge prior of every type tuple centred on the
    # pooled model of its tuple length instead of 0 (ST-factors, a baseline
    # without sharing, keeps the paper's prior).
    "shrink_to_pooled": (_bool, False),
    # Every lookahead: the same noise for every action compared (variance reduction).
    "common_random_numbers": (_bool, False),
    # Every lookahead: the rollouts' noise times this (0: the model's mean).
    "noise_scale": (_nonnegative_float, 1.0),
}


def beyond_options(config: Mapping[str, Any]) -> dict[str, Any]:
    """The options beyond the paper of a resolved configuration, defaults filled in."""
    return {key: config.get("beyond", {}).get(key, default) for key, (_, default) in BEYOND.items()}


def _nonempty(value, where):
    if not isinstance(value, list) or not value:
        raise ValueError(f"{where} must be a non-empty list, got {value!r}")
    return value


def resolve_config(preset: StrPath | dict[str, Any], *, sizes: Iterable[int] | None = None, trials: int | None = None,
                   episodes: int | None = None, seed: int | None = None,
                   domain: CollectingDomain | None = None) -> dict[str, Any]:
    """The validated configuration of a run: a preset with the command line's
    overrides, plus the simulator's constants.

    Parameters
    ----------
    preset : str, path or dict
        A name in :data:`PRESETS`, a ``.toml`` path, or an already loaded dict.
    sizes : list of int, optional
    trials, episodes, seed : int, optional
        Override the preset's ``grid.sizes``, ``grid.trials``,
        ``evaluation.episodes`` and ``seed``.
    domain : LakeCrossing, optional
        The lake with the paper's constants by default; its ``to_config()``
        becomes part of the configuration.

    Returns
    -------
    dict
        JSON-ready; the same dict for the same inputs (lists sorted).
    """
    raw = load_preset(preset) if not isinstance(preset, dict) else json.loads(json.dumps(preset))
    if not isinstance(raw, dict):
        raise TypeError(f"preset must describe a table, got {type(raw).__name__}")
    overrides: dict[tuple[str, str], Any] = {("grid", "sizes"): sizes, ("grid", "trials"): trials,
                                             ("evaluation", "episodes"): episodes}
    for (section, key), value in overrides.items():
        if value is not None:
            raw.setdefault(section, {})[key] = list(value) if key == "sizes" else value
    if seed is not None:
        raw["seed"] = seed
    unknown = sorted(set(raw) - set(_SCHEMA) - {"name", "seed", "beyond"})
    if unknown:
        raise ValueError(f"preset: unknown keys {unknown}; expected name, seed and sections "
                         f"{sorted(_SCHEMA)} (and optionally [beyond])")
    name = raw.get("name", "custom")
    if not isinstance(name, str):
        raise TypeError(f"preset: name must be a string, got {name!r}")
    config = {"name": name, "seed": _int(raw.get("seed", 0), "seed", 0)}
    for section, keys in _SCHEMA.items():
        table = raw.get(section)
        if not isinstance(table, dict):
            raise ValueError(f"preset: missing section [{section}] (keys {sorted(keys)})")
        missing = sorted(set(keys) - set(table))
        extra = sorted(set(table) - set(keys))
        if missing or extra:
            raise ValueError(
                f"preset [{section}]: missing keys {missing}, unknown keys {extra}; expected {sorted(keys)}"
            )
        config[section] = {key: check(table[key], f"{section}.{key}") for key, check in keys.items()}
    beyond = raw.get("beyond", {})
    if not isinstance(beyond, dict):
        raise ValueError(f"preset: [beyond] must be a table of options {sorted(BEYOND)}, got {beyond!r}")
    extra = sorted(set(beyond) - set(BEYOND))
    if extra:
        raise ValueError(f"preset [beyond]: unknown keys {extra}; expected some of {sorted(BEYOND)}")
    options = {key: check(beyond[key], f"beyond.{key}") if key in beyond else default
               for key, (check, default) in BEYOND.items()}
    if any(options[key] != default for key, (_, default) in BEYOND.items()):
        config["beyond"] = options
    if not config["grid"]["methods"] and not config["grid"]["baselines"]:
        raise ValueError("preset: grid.methods and grid.baselines are both empty: nothing to run")
    domain = resolve_domain(domain)
    if not callable(getattr(domain, "to_config", None)):
        raise TypeError(f"domain must provide to_config() to be recorded with the run, got {type(domain).__name__}")
    config["domain"] = domain.to_config()
    return json.loads(json.dumps(config))  # plain JSON types only


def config_digest(config: Mapping[str, Any]) -> str:
    """A short stable digest of a configuration."""
    return hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()[:16]
