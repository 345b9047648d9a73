"""Data and models: every bad input refused clearly before work starts.

In scikit-learn's bad-input style: each class of bad input found by the
battery gets a ``pytest.raises(ValueError, match=...)`` naming the argument,
file or field:

1. resource exhaustion: an absurd sample count, an ``.npy`` header or a
   domain description claiming an absurd size, huge or deeply nested JSON
   metadata (refused before allocating: these tests run in milliseconds);
2. crafted metadata and arrays of a model file: refused at load, or the
   loaded model works (scores, samples, saves and reloads);
3. finite but extreme states: ``fit`` refuses them rather than return a
   model with non-finite parameters.
"""

import json
import struct
import time
import warnings
import zipfile

import numpy as np
import pytest

from mtfactors import Transitions, collect_episodes, collect_uniform
from mtfactors import _io as io_module
from mtfactors import _validation as validation
from mtfactors._io import atomic_savez, load_npz
from mtfactors.data import FORMAT, FORMAT_VERSION
from mtfactors.envs.beads import BeadsOnAWire
from mtfactors.envs.gym_env import LakeCrossingEnv
from mtfactors.envs.lake import LakeCrossing, LakeParams
from mtfactors.gaussian import GaussianParameters
from mtfactors.models import MTFactors, STFactors, load_model, select_model

BEADS = BeadsOnAWire()


@pytest.fixture(scope="module")
def beads_data():
    return collect_uniform(150, random_state=0, domain=BEADS)


@pytest.fixture(scope="module")
def beads_test():
    return collect_uniform(40, random_state=1, domain=BEADS)


@pytest.fixture(scope="module")
def model_files(beads_data, tmp_path_factory):
    folder = tmp_path_factory.mktemp("models")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        models = {"st": STFactors(BEADS, ridge=0.3).fit(beads_data),
                  "mt": MTFactors(BEADS, n_components=2, n_gibbs_samples=3, max_iter=4, random_state=0).fit(beads_data)}
    for kind, model in models.items():
        model.save(folder / f"{kind}.npz")
    return {kind: folder / f"{kind}.npz" for kind in models}


def _fast(seconds=5.0):
    """A timer: returns a function that tells whether less than ``seconds`` passed since this call. A guard
    against real work (reading or allocating what a file claims takes minutes or fails), not a benchmark: the
    limit is far above the milliseconds a refusal takes, so a loaded machine does not fail it."""
    start = time.perf_counter()
    return lambda: time.perf_counter() - start < seconds


# ------------------------------------------------------ 1. resource exhaustion
def test_absurd_n_samples_is_refused_before_allocating():
    done_fast = _fast()
    with pytest.raises(ValueError, match=r"collect_uniform: n_samples=1000000000000 \(41 factors of dimension 5\) "
                                         r"would need about .* PiB of memory \(estimate\), more than this machine's"):
        collect_uniform(10**12, random_state=0)
    assert done_fast()


def test_n_samples_beyond_the_memory_limit(monkeypatch):
    monkeypatch.setattr(validation, "memory_limit", lambda: 10**6)
    with pytest.raises(ValueError, match=r"n_samples=10000 .*more than this machine's 976\.6 KiB"):
        collect_uniform(10_000, random_state=0, domain=BEADS)
    assert collect_uniform(10, random_state=0, domain=BEADS).n_samples == 10  # below the limit: collected


def test_absurd_n_episodes_is_refused_before_running():
    done_fast = _fast()
    with pytest.raises(ValueError, match=r"collect_episodes: n_episodes=1000000000000000 .*would need about"):
        collect_episodes(LakeCrossingEnv(), n_episodes=10**15, random_state=0)
    assert done_fast()


def test_check_memory_and_the_memory_limit(monkeypatch):
    assert validation.memory_limit() > 2**20
    with pytest.raises(ValueError, match=r"the thing would need about 1\.0 PiB of memory .*; do less"):
        validation.check_memory(2**50, "the thing", "do less")
    assert validation.check_memory(1024, "a little") == validation.memory_limit()

    def no_sysconf(name):
        raise ValueError(f"unknown {name}")

    monkeypatch.setattr(validation.os, "sysconf", no_sysconf)
    assert validation.memory_limit() == validation.FALLBACK_MEMORY_BYTES


def _meta(fmt=FORMAT, **extra):
    return {"format": fmt, "version": 1, **extra}


def _write_member(archive, name, header=None, data=b"", raw_header=None, compress=zipfile.ZIP_STORED):
    """A zip member with a hand-made .npy header (``header`` a dict, or ``raw_header`` bytes) and ``data``."""
    info = zipfile.ZipInfo(name)
    info.compress_type = compress
    with archive.open(info, "w") as handle:
        if raw_header is not None:
            handle.write(raw_header)
        else:
            np.lib.format.write_array_header_1_0(handle, header)
        handle.write(data)


def _crafted_npz(path, members, meta=None):
    """An .npz with valid metadata and the crafted ``members`` [(name, kwargs of _write_member)]."""
    with zipfile.ZipFile(path, "w") as archive:
        with archive.open("__meta__.npy", "w") as handle:
            np.lib.format.write_array(handle, np.array(json.dumps(_meta() if meta is None else meta)))
        for name, kwargs in members:
            _write_member(archive, name, **kwargs)
    return path


def _header(shape, descr="<f8"):
    return {"descr": descr, "fortran_order": False, "shape": shape}


def _raw(text, version=(1, 0)):
    """A .npy magic and a header of arbitrary ``text``."""
    body = text.encode("latin1")
    length = struct.pack("<H", len(body)) if version == (1, 0) else struct.pack("<I", len(body))
    return np.lib.format.magic(*version) + length + body


@pytest.mark.parametrize(
    "name, members, match",
    [
        ("huge.npz", [("states.npy", {"header": _header((10**12,)), "data": b"\0" * 64})],
         r"states\.npy claims shape \(1000000000000,\) of float64 \(7\.3 TiB\) but holds only 64 bytes"),
        ("huge2d.npz", [("states.npy", {"header": _header((2**32, 2**32)), "data": b"\0" * 8})],
         r"states\.npy claims shape \(4294967296, 4294967296\) of float64"),
        ("deflated.npz", [("states.npy", {"header": _header((10**9, 41, 5)), "data": b"\0" * 4096,
                                          "compress": zipfile.ZIP_DEFLATED})],
         r"states\.npy claims shape \(1000000000, 41, 5\) of float64 .* but holds only 4096 bytes"),
        ("object.npz", [("states.npy", {"header": _header((3,), "|O"), "data": b"\0" * 24})],
         r"states\.npy has dtype object, which only pickle could read \(refused\)"),
        ("garbage-header.npz", [("states.npy", {"raw_header": _raw("this is not a dict\n")})],
         r"states\.npy has a malformed \.npy header"),
        ("bad-magic.npz", [("states.npy", {"raw_header": b"NOTNUMPY" + b"\0" * 32})],
         r"states\.npy has a malformed \.npy header"),
        ("nested-header.npz", [("states.npy", {"raw_header": _raw("(" * 3000 + ")" * 3000 + "\n")})],
         r"states\.npy has a malformed \.npy header"),
        ("huge-header.npz", [("states.npy", {"raw_header": _raw(" " * 200_000 + "\n", (2, 0))})],
         r"states\.npy has a malformed \.npy header"),
        ("version3.npz", [("states.npy", {"raw_header": np.lib.format.magic(3, 0) + b"\0" * 16})],
         r"states\.npy has a malformed \.npy header \(unsupported \.npy format version \(3, 0\)\)"),
        ("negative.npz", [("states.npy", {"raw_header": _raw(
            "{'descr': '<f8', 'fortran_order': False, 'shape': (-5,), }\n")})],
         r"states\.npy has a negative shape \(-5,\)"),
        ("zero-size.npz", [("states.npy", {"header": _header((10**12,), "V0")})],
         r"states\.npy has dtype \|V0 of size 0 with shape \(1000000000000,\)"),
        ("not-npy.npz", [("readme.txt", {"raw_header": b"hello"})], r"member 'readme\.txt' is not a \.npy array"),
        ("truncated-header.npz", [("states.npy", {"raw_header": np.lib.format.magic(1, 0)})],
         r"states\.npy has a malformed \.npy header"),
    ],
)
def test_crafted_npy_headers_are_refused_before_reading(tmp_path, name, members, match):
    path = _crafted_npz(tmp_path / name, members)
    done_fast = _fast()
    with pytest.raises(ValueError, match=f"{name}: not a readable .npz file: " + match):
        load_npz(path, FORMAT, FORMAT_VERSION)
    with pytest.raises(ValueError, match=name):  # the same for every format
        Transitions.load(path)
    with pytest.raises(ValueError, match=name):
        load_model(path)
    assert done_fast()


def test_valid_files_still_load_stored_or_compressed(tmp_path, beads_data):
    arrays = {"states": beads_data.states, "flags": np.array([True, False]), "empty": np.zeros((0, 3))}
    meta = json.dumps(_meta(n_actions=3))
    np.savez(tmp_path / "stored.npz", __meta__=np.array(meta), **arrays)
    np.savez_compressed(tmp_path / "compressed.npz", __meta__=np.array(meta), **arrays)
    for name in ("stored.npz", "compressed.npz"):
        loaded_meta, loaded = load_npz(tmp_path / name, FORMAT, FORMAT_VERSION)
        assert loaded_meta == json.loads(meta) and loaded.keys() == arrays.keys()
        for key, array in arrays.items():
            assert loaded[key].dtype == array.dtype
            np.testing.assert_array_equal(loaded[key], array)


def test_a_duplicate_member_is_refused(tmp_path):
    path = tmp_path / "twice.npz"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # zipfile warns of the duplicate name
        _crafted_npz(path, [("w.npy", {"header": _header((1,)), "data": b"\0" * 8})] * 2)
    with pytest.raises(ValueError, match=r"twice\.npz: not a readable \.npz file: member 'w\.npy' appears twice"):
        load_npz(path, FORMAT, FORMAT_VERSION)


def test_arrays_beyond_the_memory_limit_are_refused_before_reading(tmp_path, monkeypatch):
    path = tmp_path / "big.npz"
    atomic_savez(path, _meta(), {"states": np.zeros(10_000)})
    monkeypatch.setattr(validation, "memory_limit", lambda: 50_000)
    with pytest.raises(ValueError, match=r"big\.npz: the arrays of the file would need about 7\d\.\d KiB of memory "
                                         r"\(estimate\), more than this machine's 48\.8 KiB"):
        load_npz(path, FORMAT, FORMAT_VERSION)


@pytest.mark.parametrize(
    "text, match",
    [
        ("[" * 100_000 + "]" * 100_000, r"corrupt metadata \(JSON nested too deeply"),
        ("[" * 100 + "]" * 100, r"corrupt metadata \(JSON nested more than 64 levels deep\)"),
        ('{"a": ' * 70 + "1" + "}" * 70, r"corrupt metadata \(JSON nested more than 64 levels deep\)"),
        ("1" * 5000, r"corrupt metadata \(Exceeds the limit"),
        ("{not json", r"corrupt metadata"),
    ],
)
def test_nested_or_malformed_json_metadata_is_refused(tmp_path, text, match):
    np.savez(tmp_path / "meta.npz", __meta__=np.array(text))
    with pytest.raises(ValueError, match=r"meta\.npz: " + match):
        load_npz(tmp_path / "meta.npz", FORMAT, FORMAT_VERSION)


def test_metadata_that_is_not_one_json_string_is_refused(tmp_path):
    np.savez(tmp_path / "list.npz", __meta__=np.array(['{"format": "x"}']))
    with pytest.raises(ValueError, match=r"corrupt metadata \(expected a JSON string, got an array of dtype <U15 "
                                         r"and shape \(1,\)\)"):
        load_npz(tmp_path / "list.npz", FORMAT, FORMAT_VERSION)
    np.savez(tmp_path / "bytes.npz", __meta__=np.array(b"{}"))
    with pytest.raises(ValueError, match="corrupt metadata"):
        load_npz(tmp_path / "bytes.npz", FORMAT, FORMAT_VERSION)
    atomic_savez(tmp_path / "bool.npz", {"format": FORMAT, "version": True}, {})
    with pytest.raises(ValueError, match="unsupported mtfactors.transitions version True"):
        load_npz(tmp_path / "bool.npz", FORMAT, FORMAT_VERSION)


def test_huge_metadata_is_refused(tmp_path, monkeypatch):
    monkeypatch.setattr(io_module, "MAX_META_CHARS", 1000)
    atomic_savez(tmp_path / "long.npz", _meta(note="x" * 2000), {})
    with pytest.raises(ValueError, match=r"long\.npz: metadata too large: .*more than the limit of 1000 characters"):
        load_npz(tmp_path / "long.npz", FORMAT, FORMAT_VERSION)
    assert io_module.MAX_META_CHARS == 1000 and validation.MAX_FACTORS == 10_000


def _lake_transitions_with(tmp_path, name, edit):
    data = collect_uniform(5, random_state=0)
    data.save(tmp_path / "good.npz")
    with np.load(tmp_path / "good.npz", allow_pickle=False) as handle:
        arrays = {key: handle[key] for key in handle.files}
    meta = json.loads(str(arrays.pop("__meta__")))
    edit(meta, arrays)
    atomic_savez(tmp_path / name, meta, arrays)
    return tmp_path / name


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda meta, arrays: meta["domain"]["params"].update(n_objects_per_type=[10**9]),
         r"domain: n_objects_per_type claims 1000000000 objects, more than the limit of 10000"),
        (lambda meta, arrays: meta["domain"]["params"].update(n_objects_per_type=[0] * 20_000),
         r"domain: n_objects_per_type lists 20000 types, more than the limit of 10000"),
        (lambda meta, arrays: meta["domain"]["params"].update(max_neighbours=10**9),
         r"domain: max_neighbours is 1000000000, more than the limit of 10000"),
        (lambda meta, arrays: meta["domain"]["params"].update(n_objects_per_type=[2, 3], inertia=[0.05, 0.1, 0.2],
                                                              rho=0.1),
         r"states have 41 factors of dimension 5, the file's domain has 6 of dimension 5"),
        (lambda meta, arrays: meta["domain"]["params"].update(inertia=[0.1]), r"domain: invalid lake config"),
        (lambda meta, arrays: meta.update(n_actions=7), r"n_actions is 7, the file's domain has 5 actions"),
        (lambda meta, arrays: meta.update(n_actions=5.0), r"invalid transitions: n_actions must be an int"),
        (lambda meta, arrays: arrays.update(states=arrays["states"].astype(str)),
         r"invalid transitions: states must be a real numeric array, got dtype <U"),
        (lambda meta, arrays: arrays.update(object_types=arrays["object_types"] - 1),
         r"invalid transitions: object_types must be >= 0"),
        (lambda meta, arrays: arrays.update(actions=arrays["actions"].astype(float)),
         r"invalid transitions: actions must be an integer array"),
    ],
)
def test_crafted_transitions_files_are_refused_at_load(tmp_path, edit, match):
    path = _lake_transitions_with(tmp_path, "crafted.npz", edit)
    done_fast = _fast()
    with pytest.raises(ValueError, match=r"crafted\.npz: .*" + match):
        Transitions.load(path)
    assert done_fast()


def test_a_domain_claiming_absurd_size_is_refused_in_a_model_file(model_files, tmp_path):
    path = _rewrite(model_files["mt"], tmp_path / "claims.npz",
                    lambda meta, arrays: meta["domain"].update(n_objects_per_type=[10**9, 1]))
    done_fast = _fast()
    with pytest.raises(ValueError, match=r"claims\.npz: domain: n_objects_per_type claims 1000000001 objects"):
        load_model(path)
    assert done_fast()


def test_transitions_of_an_unknown_domain_still_load(tmp_path):
    data = collect_uniform(5, random_state=0, domain=BEADS)
    custom = Transitions(data.states, data.actions, data.next_states, domain={"domain": "custom", "size": 3})
    custom.save(tmp_path / "custom.npz")
    assert Transitions.load(tmp_path / "custom.npz").domain == {"domain": "custom", "size": 3}


# ------------------------------------------------------ 2. crafted model files
def _rewrite(path, out, edit):
    with np.load(path, allow_pickle=False) as handle:
        arrays = {name: handle[name] for name in handle.files}
    meta = json.loads(str(arrays.pop("__meta__")))
    edit(meta, arrays)
    atomic_savez(out, meta, arrays)
    return out


def _works(model, data, tmp_path):
    """The loaded model scores, samples, saves and reloads to the same predictions."""
    log_likelihood = model.log_likelihood(data)
    assert log_likelihood.shape == (data.n_samples,) and not np.any(np.isnan(log_likelihood))
    states, actions = data.states[:4], data.actions[:4]
    assert np.all(np.isfinite(model.sample_next(states, actions, 0)))
    assert np.all(np.isfinite(model.sample_agent_alone(states[:, 0], actions, 0)))
    model.save(tmp_path / "again.npz")
    again = load_model(tmp_path / "again.npz")
    np.testing.assert_array_equal(again.log_likelihood(data), log_likelihood)
    np.testing.assert_array_equal(again.sample_next(states, actions, 3), model.sample_next(states, actions, 3))


def _set_meta(**values):
    return lambda meta, arrays: meta.update(values)


def _set_array(name, change):
    return lambda meta, arrays: arrays.update({name: change(arrays[name])})


def _set_hyper(**values):
    return lambda meta, arrays: meta["hyperparameters"].update(values)


def _nan_first(array):
    array = array.astype(float)
    array.flat[0] = np.nan
    return array


def _swap_first_rows(array):
    return array[[1, 0, *range(2, len(array))]]


REFUSED = [
    ("st", _set_meta(lengths=[]), r"lengths must be a non-empty list of tuple lengths, got \[\]"),
    ("mt", _set_meta(lengths=[]), r"lengths must be a non-empty list"),
    ("st", _set_meta(lengths=5), r"lengths must be a non-empty list of tuple lengths, got 5"),
    ("st", _set_meta(lengths=[2]), r"lengths must include 1 \(the factors alone and the pooled fallback\)"),
    ("st", _set_meta(lengths=["1", 2]), r"lengths must be ints in \[1, 2\] \(the domain's longest tuple\)"),
    ("st", _set_meta(lengths=[True, 2]), r"lengths must be ints in \[1, 2\]"),
    ("mt", _set_meta(lengths=[1, 2, 3]), r"lengths must be ints in \[1, 2\]"),
    ("st", _set_meta(lengths=[1, 1, 2]), r"lengths must be distinct"),
    ("st", _set_array("weights_1", _nan_first), r"weights_1 must be finite, got 1 NaN/inf entries"),
    ("mt", _set_array("weights_2", lambda w: np.full_like(w, np.inf)), r"weights_2 must be finite"),
    ("mt", _set_array("covariance_1", _nan_first), r"covariance_1 must be finite"),
    ("st", _set_array("weights_2", lambda w: w[:, :-1]), r"weights_2 must have shape \(n_models, 36, 3\), got"),
    ("st", _set_array("weights_1", lambda w: w[0]), r"weights_1 must have shape \(n_models, 15, 3\)"),
    ("mt", _set_array("weights_1", lambda w: w[:0]), r"weights_1 must hold at least one model"),
    ("st", _set_array("weights_1", lambda w: w.astype(str)), r"weights_1 must hold real numbers, got dtype <U"),
    ("st", _set_array("covariance_2", lambda c: c[:-1]), r"covariance_2 must have shape \(\d+, 3, 3\)"),
    ("st", _set_array("covariance_1", lambda c: -c), r"covariance_1 must be positive definite, model 0 is not"),
    ("mt", _set_array("covariance_2", lambda c: np.concatenate([c[:1], -c[1:2], c[2:]])),
     r"covariance_2 must be positive definite, model 1 is not"),
    ("st", _set_array("covariance_1", lambda c: c + np.triu(np.ones(3), 1)), r"covariance_1 must be symmetric"),
    ("st", _set_array("covariance_1", lambda c: c * 1e-320), r"covariance_1 are not usable: precision not finite"),
    ("st", _set_array("covariance_1", lambda c: c * 1e250), r"variances up to .* \(more than 1e\+200\)"),
    ("mt", _set_array("weights_1", lambda w: w + 1e200), r"weights up to 1e\+200 \(more than 1e\+100\)"),
    ("st", lambda meta, arrays: arrays.pop("covariance_2"), r"missing array 'covariance_2'"),
    ("st", lambda meta, arrays: arrays.pop("keys_1"), r"missing array 'keys_1'"),
    ("mt", lambda meta, arrays: arrays.pop("fitted_1"), r"missing array 'fitted_1'"),
    ("st", _set_array("keys_2", lambda k: k + 100), r"keys_2 must be factors in \[0, 12\]"),
    ("st", _set_array("keys_2", lambda k: k[:-1]), r"keys_2 do not match the parameters: expected shape"),
    ("st", _set_array("keys_2", lambda k: k.astype(float)), r"keys_2 must hold integers, got dtype float64"),
    ("st", _set_array("keys_2", _swap_first_rows), r"keys_2 are not sorted and unique"),
    ("st", _set_array("n_rows_1", lambda n: -n), r"n_rows_1 must be >= 0"),
    ("st", _set_array("n_rows_2", lambda n: n[:-1]), r"n_rows_2 must have shape \(\d+,\)"),
    ("mt", _set_array("assignments", lambda a: a + 5), r"assignments must be \(K, 12\) types in 1\.\.2 with K >= 1"),
    ("mt", _set_array("assignments", lambda a: a * 0), r"assignments must be .* values 0\.\.0"),
    ("mt", _set_array("assignments", lambda a: a[:0]), r"assignments must be .*got shape \(0, 12\)"),
    ("mt", _set_array("assignments", lambda a: a[:, :-1]), r"assignments must be .*got shape \(\d+, 11\)"),
    ("mt", _set_array("assignments", lambda a: a.astype(float)), r"assignments must hold integers"),
    ("mt", _set_array("fitted_2", lambda f: f[:-1]), r"fitted_2 does not match the parameters: expected 9 flags"),
    ("mt", _set_array("fitted_1", lambda f: f.astype(int)), r"fitted_1 must hold booleans, got dtype int64"),
    ("mt", _set_array("log_likelihood", lambda v: v[None]), r"log_likelihood must have shape \(n_iter,\)"),
    ("mt", _set_array("analytic_log_likelihood", lambda v: v.astype(str)), r"analytic_log_likelihood must hold"),
    ("mt", _set_meta(summary=[1]), r"summary must be a dict with converged true or false"),
    ("mt", _set_meta(summary={"converged": "yes"}), r"summary must be a dict with converged true or false"),
    ("mt", _set_hyper(n_components=13), r"n_components must be <= the number of objects \(12\)"),
    ("mt", _set_hyper(n_components=3), r"fitted_1 does not match the parameters"),
    ("st", _set_hyper(ridge=float("nan")), r"ridge must be finite"),
    ("st", _set_hyper(extra_features="yes"), r"extra_features must be True or False"),
    ("st", _set_hyper(covariance_floor=-1.0), r"covariance_floor must be > 0"),
    ("st", _set_hyper(depth=3), r"unexpected keyword argument 'depth'"),
    ("st", _set_meta(kind="mt"), r"missing array 'fitted_1'"),
    ("mt", _set_meta(kind="st"), r"unexpected keyword argument 'n_components'"),
]


@pytest.mark.parametrize("kind, edit, match", REFUSED)
def test_crafted_model_files_are_refused_at_load(model_files, tmp_path, kind, edit, match):
    path = _rewrite(model_files[kind], tmp_path / "crafted.npz", edit)
    with pytest.raises(ValueError, match=r"crafted\.npz: corrupt or inconsistent model file .*" + match):
        load_model(path)


ACCEPTED = [
    ("st", lambda meta, arrays: arrays.update(junk=np.zeros(3))),  # an unknown array is ignored
    ("mt", lambda meta, arrays: arrays.update(junk=np.zeros(3))),
    ("mt", _set_array("log_likelihood", _nan_first)),  # a diagnostic, not a parameter
    ("mt", _set_array("fitted_2", np.zeros_like)),  # no model of pairs: every pair falls back to the factor alone
    ("mt", _set_array("fitted_1", np.zeros_like)),  # ... and every factor to the pooled model
    ("mt", _set_meta(lengths=[1])),  # the pairs' models dropped: the fallback
    ("st", _set_meta(lengths=[1])),
    ("st", _set_array("weights_1", lambda w: w.astype(np.float32))),
    ("mt", _set_array("assignments", lambda a: np.ones_like(a))),  # one type for every object
    ("mt", _set_meta(summary={})),
]


@pytest.mark.parametrize("kind, edit", ACCEPTED)
def test_crafted_but_consistent_model_files_load_and_work(model_files, beads_test, tmp_path, kind, edit):
    model = load_model(_rewrite(model_files[kind], tmp_path / "crafted.npz", edit))
    _works(model, beads_test, tmp_path)


MUTATIONS = {
    "nan": lambda a: _nan_first(a) if a.size else a,
    "negate": lambda a: ~a if a.dtype == bool else -a,
    "drop-last": lambda a: a[:-1],
    "repeat-first": lambda a: np.concatenate([a[:1], a]) if a.ndim else a,
    "empty": lambda a: a[:0] if a.ndim else a.reshape(1)[:0],
    "scalar": lambda a: a.reshape(-1)[0] if a.size else np.float64(0.0),
    "transpose": lambda a: a.T,
    "float": lambda a: a.astype(float),
    "int": lambda a: a.astype(np.int64),
    "huge": lambda a: a * 1e300 if a.dtype.kind == "f" else a,
    "tiny": lambda a: a * 1e-300 if a.dtype.kind == "f" else a,
}


@pytest.mark.parametrize("kind", ["st", "mt"])
def test_every_crafted_array_is_refused_at_load_or_works(model_files, beads_test, tmp_path, kind):
    """A battery over every array of the file and every mutation: the load either refuses with a
    ValueError naming the file, or gives a model that scores, samples, saves and reloads."""
    outcomes = _battery(model_files[kind], beads_test, tmp_path)
    assert outcomes["refused"] > 0 and outcomes["works"] > 0


def _battery(model_file, test, tmp_path):
    """Every mutation of every array of ``model_file``: refused at load (the message names the file) or a model
    that works; returns how many of each."""
    with np.load(model_file, allow_pickle=False) as handle:
        names = [name for name in handle.files if name != "__meta__"]
    outcomes = {"refused": 0, "works": 0, "names": names}
    for name in names:
        for mutation, change in MUTATIONS.items():
            path = _rewrite(model_file, tmp_path / f"{name}-{mutation}.npz", _set_array(name, change))
            try:
                model = load_model(path)
            except ValueError as error:
                assert f"{name}-{mutation}.npz" in str(error)
                outcomes["refused"] += 1
                continue
            try:
                _works(model, test, tmp_path)
            except Exception as error:  # pragma: no cover  (the message says which file)
                raise AssertionError(f"{name} {mutation}: loaded but does not work: {error!r}") from error
            outcomes["works"] += 1
    return outcomes


@pytest.fixture(scope="module")
def herding_files(tmp_path_factory):
    from mtfactors.envs import Herding

    herd = Herding(n_objects_per_type=(3, 3))
    data = collect_uniform(120, random_state=0, domain=herd)
    folder = tmp_path_factory.mktemp("herding-models")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        models = {"st": STFactors(herd).fit(data),
                  "mt": MTFactors(herd, n_components=2, n_gibbs_samples=3, max_iter=4, random_state=0).fit(data)}
    for kind, model in models.items():
        model.save(folder / f"{kind}.npz")
    return {kind: folder / f"{kind}.npz" for kind in models}, collect_uniform(30, random_state=1, domain=herd)


@pytest.mark.parametrize("kind", ["st", "mt"])
def test_every_crafted_array_of_a_categorical_model_is_refused_at_load_or_works(herding_files, tmp_path, kind):
    """The same battery on the categorical family's files (counts and prior centres instead of weights and
    covariances)."""
    files, test = herding_files
    outcomes = _battery(files[kind], test, tmp_path)
    assert {"counts_1", "centre_1", "counts_2", "centre_2"} <= set(outcomes["names"])
    assert outcomes["refused"] > 0 and outcomes["works"] > 0


def test_a_model_file_without_metadata_fields_is_refused(model_files, tmp_path):
    path = _rewrite(model_files["mt"], tmp_path / "nolengths.npz", lambda meta, arrays: meta.pop("lengths"))
    with pytest.raises(ValueError, match=r"nolengths\.npz: .*lengths must be a non-empty list .*got None"):
        load_model(path)


# ------------------------------------------------------ 3. extreme states in fit
def _scaled(data, states=1.0, next_states=None):
    next_states = states if next_states is None else next_states
    return Transitions(data.states * states, data.actions, data.next_states * next_states, data.object_types,
                       n_actions=data.n_actions, domain=data.domain)


MODELS = {
    "st": lambda: STFactors(BEADS),
    "mt": lambda: MTFactors(BEADS, n_components=2, n_gibbs_samples=2, max_iter=3, random_state=0),
}


@pytest.mark.parametrize("kind", ["st", "mt"])
@pytest.mark.parametrize("scale", [1e62, 1e100, 1e200, 1e300])
def test_fit_refuses_states_whose_features_overflow(beads_data, kind, scale):
    model = MODELS[kind]()
    done_fast = _fast()
    with pytest.raises(ValueError, match=r"transitions: states too large: their features overflow float64 "
                                         r"\(the largest \|state / state_scale\| is .*\); rescale the domain's "
                                         r"state_scale or the data"):
        model.fit(_scaled(beads_data, scale))
    assert done_fast()
    assert not hasattr(model, "parameters_")


def test_fit_refuses_state_changes_whose_squares_overflow(beads_data):
    extreme = Transitions(beads_data.states, beads_data.actions, beads_data.next_states + 1e150)
    with pytest.raises(ValueError, match=r"state changes too large: their squares overflow float64 "
                                         r"\(\|next_state - state\| up to 1e\+150"):
        STFactors(BEADS).fit(extreme)


def test_fit_refuses_parameters_beyond_the_usable_range(beads_data):
    # changes of 1e110 pass the overflow bound but fit weights beyond MAX_WEIGHT: refused, not returned
    extreme = Transitions(beads_data.states, beads_data.actions, beads_data.next_states * 1e110)
    model = STFactors(BEADS)
    with pytest.raises(ValueError, match=r"transitions: the fit gave unusable parameters \(weights up to .*"
                                         r"\(more than 1e\+100\)"):
        model.fit(extreme)
    with pytest.raises(ValueError, match="not fitted yet"):
        model.score(beads_data)


@pytest.mark.parametrize("kind", ["st", "mt"])
@pytest.mark.parametrize("scale", [1e5, 1e20, 1e40, 1e60])
def test_large_but_representable_states_give_a_working_model(beads_data, beads_test, tmp_path, kind, scale):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = MODELS[kind]().fit(_scaled(beads_data, scale))
    assert all(not params.problems() for params in model.parameters_.values())
    log_likelihood = model.log_likelihood(_scaled(beads_test, scale))
    assert np.all(np.isfinite(log_likelihood))
    model.save(tmp_path / "large.npz")
    np.testing.assert_array_equal(load_model(tmp_path / "large.npz").log_likelihood(_scaled(beads_test, scale)),
                                  log_likelihood)


def test_scoring_refuses_states_whose_features_overflow(model_files, beads_test):
    model = load_model(model_files["st"])
    with pytest.raises(ValueError, match="transitions: states too large"):
        model.log_likelihood(_scaled(beads_test, 1e100))


def test_select_model_refuses_extreme_states_before_any_fit(beads_data):
    done_fast = _fast()
    with pytest.raises(ValueError, match="transitions: states too large"):
        select_model(_scaled(beads_data, 1e100), "mt", random_state=0, domain=BEADS)
    with pytest.raises(ValueError, match="ridge must be >= 0"):  # a bad value late in the grid: before the first fit
        select_model(beads_data, "st", random_state=0, domain=BEADS, grid={"ridge": [1.0, 0.1, -1.0]})
    assert done_fast()


@pytest.mark.parametrize("kind", ["st", "mt"])
def test_fit_refuses_data_where_no_factor_is_ever_alone(kind):
    lake = LakeCrossing(LakeParams(n_objects_per_type=(2, 1), inertia=(0.05, 0.01, 0.3), radius=1000.0))
    crowded = collect_uniform(30, random_state=0, domain=lake)
    model = STFactors(lake) if kind == "st" else MTFactors(lake, n_components=2, random_state=0)
    with pytest.raises(ValueError, match=r"transitions: no factor is ever alone .*the pooled fallback model"):
        model.fit(crowded)
    with pytest.raises(ValueError, match="not fitted yet"):  # no half-fitted model is left behind
        model.sample_next(crowded.states[:1], crowded.actions[:1], 0)


def test_mt_fit_refuses_models_beyond_the_memory_limit(beads_data, monkeypatch):
    small = beads_data.subset(np.arange(5))
    monkeypatch.setattr(validation, "memory_limit", lambda: 10_000)  # the rows fit, the 30 models do not
    with pytest.raises(ValueError, match=r"MTFactors: n_components=4 on tuples of up to 2 factors \(30 models, "
                                         r"\(C\+1\)\^L per length L\) would need about .* more than this machine's"):
        MTFactors(BEADS, random_state=0).fit(small)
    with pytest.raises(ValueError, match=r"STFactors.fit: transitions of 150 samples of 13 factors would need"):
        STFactors(BEADS).fit(beads_data)


def test_usable_parameters_have_no_problems():
    params = GaussianParameters.from_weights_and_covariance(np.ones((2, 4, 3)), np.broadcast_to(np.eye(3), (2, 3, 3)))
    assert params.problems() == []
    params.weights[0, 0, 0] = np.nan
    assert params.problems() == ["weights not finite"]


def test_a_lake_built_in_python_is_limited_like_one_read_from_a_file():
    from mtfactors import LakeParams

    with pytest.raises(ValueError, match="claims 1000000000 objects of 1 types, more than the limit of 10000"):
        LakeParams(n_objects_per_type=(10**9,), inertia=(0.05, 0.01), rho=((1, 1), (1, 1)))
