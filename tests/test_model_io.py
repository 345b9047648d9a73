"""save / load_model: .npz + JSON, no pickle, a format version, clear errors."""

import json
import zipfile

import numpy as np
import pytest
from synthetic_domain import BeadsOnAWire

from mtfactors import collect_uniform
from mtfactors._io import atomic_savez
from mtfactors.envs.lake import LakeCrossing, LakeParams
from mtfactors.models import MTFactors, STFactors, load_model
from mtfactors.models.base import MODEL_FORMAT, MODEL_VERSION

BEADS = BeadsOnAWire()


@pytest.fixture(scope="module")
def lake_data():
    return collect_uniform(300, random_state=8)


@pytest.fixture(scope="module")
def lake_models(lake_data):
    return {"st": STFactors(ridge=0.3).fit(lake_data),
            "mt": MTFactors(n_components=2, ridge=0.3, n_gibbs_samples=4, random_state=1).fit(lake_data)}


@pytest.mark.parametrize("kind", ["st", "mt"])
def test_save_load_gives_identical_predictions(kind, lake_models, tmp_path):
    model = lake_models[kind]
    path = tmp_path / f"{kind}.npz"
    model.save(path)
    loaded = load_model(path)  # the lake is rebuilt from the file
    assert type(loaded) is type(model) and loaded.get_params().keys() == model.get_params().keys()
    for name, value in model.get_params().items():
        if name not in ("domain", "random_state"):
            assert getattr(loaded, name) == value
    assert loaded.domain.to_config() == model._domain().to_config()  # model.domain is None: the default lake
    test = collect_uniform(40, random_state=9)
    np.testing.assert_array_equal(loaded.log_likelihood(test), model.log_likelihood(test))
    states = test.states[:6].reshape(2, 3, 41, 5)
    actions = test.actions[:6].reshape(2, 3)
    np.testing.assert_array_equal(loaded.sample_next(states, actions, 5), model.sample_next(states, actions, 5))
    np.testing.assert_array_equal(loaded.sample_agent_alone(states[..., 0, :], actions, 5),
                                  model.sample_agent_alone(states[..., 0, :], actions, 5))
    if kind == "mt":
        np.testing.assert_array_equal(loaded.assignments_, model.assignments_)
        np.testing.assert_array_equal(loaded.coassignment_, model.coassignment_)
        assert loaded.log_likelihood_ == model.log_likelihood_
        assert loaded.analytic_log_likelihood_ == model.analytic_log_likelihood_
        assert loaded.converged_ == model.converged_ and loaded.n_iter_ == model.n_iter_
    # no pickle anywhere in the file
    with np.load(path, allow_pickle=False) as handle:
        assert all(handle[name].dtype != object for name in handle.files)


def test_a_non_default_lake_comes_back(tmp_path):
    lake = LakeCrossing(LakeParams(n_objects_per_type=(3, 2), inertia=(0.05, 0.01, 0.6),
                                   rho=((1, 1, 1), (1, 1, 1), (1, 1, 1))))
    data = collect_uniform(200, random_state=0, domain=lake)
    model = MTFactors(lake, n_components=2, n_gibbs_samples=2, random_state=0).fit(data)
    model.save(tmp_path / "small.npz")
    loaded = load_model(tmp_path / "small.npz")
    assert loaded.domain.n_factors == 6
    np.testing.assert_array_equal(loaded.log_likelihood(data), model.log_likelihood(data))


def test_known_domains_reload_by_name_and_others_need_the_domain_passed(tmp_path):
    data = collect_uniform(200, random_state=0, domain=BEADS)
    model = STFactors(BEADS).fit(data)
    model.save(tmp_path / "beads.npz")
    loaded = load_model(tmp_path / "beads.npz")  # the beads are rebuilt from the file's config
    assert loaded.domain.to_config() == BEADS.to_config()
    np.testing.assert_array_equal(loaded.log_likelihood(data), model.log_likelihood(data))

    class Custom(type(BEADS)):
        def to_config(self):
            return {"domain": "custom"}

    custom = Custom()
    STFactors(custom).fit(data).save(tmp_path / "custom.npz")
    with pytest.raises(ValueError, match="custom.npz: a domain config of .*got domain 'custom'.*pass the domain"):
        load_model(tmp_path / "custom.npz")
    loaded = load_model(tmp_path / "custom.npz", domain=custom)
    np.testing.assert_array_equal(loaded.log_likelihood(data), model.log_likelihood(data))
    with pytest.raises(ValueError, match="beads.npz: the model was fitted on another domain.*radius"):
        load_model(tmp_path / "beads.npz", domain=type(BEADS)(radius=4.0))


def test_save_errors(lake_data, tmp_path):
    with pytest.raises(ValueError, match="not fitted yet"):
        STFactors().save(tmp_path / "x.npz")
    model = STFactors().fit(lake_data)
    with pytest.raises(ValueError, match="path must end with .npz"):
        model.save(tmp_path / "x.pkl")


def _rewrite(path, out, edit_meta=None, edit_arrays=None):
    with np.load(path, allow_pickle=False) as handle:
        arrays = {name: handle[name] for name in handle.files}
    meta = json.loads(str(arrays.pop("__meta__")))
    if edit_meta:
        edit_meta(meta)
    if edit_arrays:
        edit_arrays(arrays)
    atomic_savez(out, meta, arrays)
    return out


def test_corrupt_foreign_and_inconsistent_files(lake_models, lake_data, tmp_path):
    good = tmp_path / "mt.npz"
    lake_models["mt"].save(good)
    st_good = tmp_path / "st.npz"
    lake_models["st"].save(st_good)

    with pytest.raises(ValueError, match="no such file"):
        load_model(tmp_path / "missing.npz")
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"this is not a zip file at all")
    with pytest.raises(ValueError, match="not a readable .npz"):
        load_model(garbage)
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(ValueError, match="not a readable .npz"):
        load_model(truncated)
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, weights=np.zeros(3))
    with pytest.raises(ValueError, match="not an mtfactors file"):
        load_model(foreign)
    data_file = tmp_path / "data.npz"
    lake_data.save(data_file)
    with pytest.raises(ValueError, match=f"expected a {MODEL_FORMAT} file, got 'mtfactors.transitions'"):
        load_model(data_file)

    def newer(meta):
        meta["version"] = MODEL_VERSION + 1

    with pytest.raises(ValueError, match="unsupported mtfactors.model version"):
        load_model(_rewrite(good, tmp_path / "newer.npz", edit_meta=newer))

    def kind(meta):
        meta["kind"] = "lstm"

    with pytest.raises(ValueError, match="unknown model kind 'lstm'"):
        load_model(_rewrite(good, tmp_path / "kind.npz", edit_meta=kind))

    def no_hyper(meta):
        del meta["hyperparameters"]

    with pytest.raises(ValueError, match="missing hyperparameters"):
        load_model(_rewrite(good, tmp_path / "hyper.npz", edit_meta=no_hyper))

    def bad_domain(meta):
        meta["domain"]["params"]["inertia"] = [0.1]

    with pytest.raises(ValueError, match="invalid lake config"):
        load_model(_rewrite(good, tmp_path / "domain.npz", edit_meta=bad_domain))

    def drop_weights(arrays):
        del arrays["weights_1"]

    with pytest.raises(ValueError, match="corrupt or inconsistent model file"):
        load_model(_rewrite(good, tmp_path / "noweights.npz", edit_arrays=drop_weights))

    def bad_types(arrays):
        arrays["assignments"] = arrays["assignments"] + 5

    with pytest.raises(ValueError, match="assignments must be"):
        load_model(_rewrite(good, tmp_path / "types.npz", edit_arrays=bad_types))

    def bad_fitted(arrays):
        arrays["fitted_2"] = arrays["fitted_2"][:-1]

    with pytest.raises(ValueError, match="fitted_2 does not match"):
        load_model(_rewrite(good, tmp_path / "fitted.npz", edit_arrays=bad_fitted))

    def bad_covariance(arrays):
        arrays["covariance_1"] = -arrays["covariance_1"]

    with pytest.raises(ValueError, match="corrupt or inconsistent model file"):
        load_model(_rewrite(good, tmp_path / "cov.npz", edit_arrays=bad_covariance))

    def bad_keys(arrays):
        arrays["keys_2"] = arrays["keys_2"][:-1]

    with pytest.raises(ValueError, match="keys_2 do not match"):
        load_model(_rewrite(st_good, tmp_path / "keys.npz", edit_arrays=bad_keys))

    def bad_hyper_value(meta):
        meta["hyperparameters"]["n_components"] = 0

    with pytest.raises(ValueError, match="n_components must be >= 1"):
        load_model(_rewrite(good, tmp_path / "c0.npz", edit_meta=bad_hyper_value))

    # a zip with a non-JSON metadata entry
    broken_meta = tmp_path / "meta.npz"
    with zipfile.ZipFile(broken_meta, "w") as archive, zipfile.ZipFile(good) as source:
        for item in source.namelist():
            if item != "__meta__.npy":
                archive.writestr(item, source.read(item))
    np.savez(tmp_path / "meta2.npz", __meta__=np.array("{not json"))
    with pytest.raises(ValueError, match="not an mtfactors file"):
        load_model(broken_meta)
    with pytest.raises(ValueError, match="corrupt metadata"):
        load_model(tmp_path / "meta2.npz")


def test_fit_does_not_change_the_domain_parameter():
    # scikit-learn's rule: fit never changes a constructor parameter (the default lake is kept privately)
    from mtfactors import collect_uniform
    from mtfactors.models import STFactors

    model = STFactors(ridge=1.0).fit(collect_uniform(200, random_state=0))
    assert model.domain is None and model.get_params()["domain"] is None
    assert model.sample_next(collect_uniform(3, random_state=1).states, [0, 1, 2], 0).shape == (3, 41, 5)


@pytest.mark.parametrize("kind", ["st", "mt"])
def test_a_version_1_file_still_loads(kind, lake_models, tmp_path):
    # What the package wrote before model files recorded their family: version 1, no family, no alpha or prior.
    model = lake_models[kind]
    path = tmp_path / "v2.npz"
    model.save(path)

    def as_version_1(meta):
        assert meta["version"] == 2 and meta["family"] == "gaussian"
        meta["version"] = 1
        del meta["family"]
        for name in ("alpha", "prior", "analytic_rows"):
            meta["hyperparameters"].pop(name, None)

    loaded = load_model(_rewrite(path, tmp_path / "v1.npz", edit_meta=as_version_1))
    assert loaded.family_.name == "gaussian" and loaded.alpha == 2.0
    test = collect_uniform(30, random_state=4)
    np.testing.assert_array_equal(loaded.log_likelihood(test), model.log_likelihood(test))


def test_a_file_of_another_family_or_context_map_is_refused(tmp_path):
    from mtfactors.envs import Herding
    from mtfactors.models import ContextMap

    herd = Herding(n_objects_per_type=(3, 3))
    model = STFactors(herd).fit(collect_uniform(50, random_state=0, domain=herd))
    path = tmp_path / "herd.npz"
    model.save(path)

    def gaussian(meta):
        meta["family"] = "gaussian"

    with pytest.raises(ValueError, match="the file holds a 'gaussian' model, the domain's entry_kinds give a "
                                         "'categorical' one"):
        load_model(_rewrite(path, tmp_path / "family.npz", edit_meta=gaussian))

    class Coarse(ContextMap):
        """The action only: one context per action, whatever the headings."""

        def n_contexts(self, length):
            return self.n_actions

        def encode(self, x_h, actions):
            return np.asarray(actions, dtype=np.int64)

        def project(self, length, prefix_length):
            return np.arange(self.n_actions)

    class CoarseHerding(Herding):
        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.context_map = Coarse(self.entry_kinds, self.n_actions)

    with pytest.raises(ValueError, match="contexts: the file's context map"):
        load_model(path, domain=CoarseHerding(n_objects_per_type=(3, 3)))
    # the coarse map itself fits and scores: 3 contexts per model
    coarse = CoarseHerding(n_objects_per_type=(3, 3))
    fitted = STFactors(coarse).fit(collect_uniform(50, random_state=0, domain=coarse))
    assert fitted.parameters_[2].theta.shape[1:] == (3, 3)
