"""The domain and transition-model protocols, the resolver, and the rebuild of a domain from its config."""

from __future__ import annotations

import numpy as np
import pytest

from mtfactors import domain as protocols
from mtfactors.domain import (
    CollectingDomain,
    Domain,
    FactoredDomain,
    FittedModel,
    NoiseDrivenModel,
    TransitionModel,
    check_provides,
    protocol_members,
)
from mtfactors.envs import LakeCrossing, LakeParams, domain_from_config, resolve_domain


def test_members_are_the_union_of_the_bases():
    assert protocol_members(FactoredDomain) == ("action_scale", "action_table", "dependency", "factor_dim",
                                                "max_dependencies", "n_actions", "n_factors", "state_scale")
    collecting = set(protocol_members(CollectingDomain))
    assert set(protocol_members(FactoredDomain)) < collecting
    assert {"sample_uniform", "sample_actions", "step", "object_types", "to_config"} < collecting
    everything = set(protocol_members(Domain))
    for part in (protocols.CollectingDomain, protocols.AgentDomain, protocols.PlanningDomain,
                 protocols.EvaluationDomain):
        assert set(protocol_members(part)) <= everything
    assert protocol_members(TransitionModel) == ("sample_next",)
    assert set(protocol_members(FittedModel)) == {"sample_next", "transition_with_noise", "n_type_samples",
                                                  "sample_agent_alone", "log_likelihood"}
    assert not any(name.startswith("_") for name in everything)


def test_the_lake_is_a_domain_and_a_noise_driven_model():
    lake = LakeCrossing()
    assert check_provides(lake, Domain, "domain") is lake
    assert check_provides(lake, NoiseDrivenModel, "model") is lake


def test_fitted_models_are_fitted_models():
    from mtfactors import collect_uniform
    from mtfactors.models import MTFactors, STFactors

    data = collect_uniform(300, random_state=0)
    for model in (STFactors().fit(data), MTFactors(n_components=2, max_iter=2, n_init=1, random_state=0).fit(data)):
        check_provides(model, FittedModel, "model")


def test_resolver_defaults_to_the_lake_and_names_every_missing_member():
    assert isinstance(resolve_domain(None), LakeCrossing)
    assert resolve_domain(None) is not resolve_domain(None)  # a new lake each time: nothing shared

    class Partial:
        n_factors = 3
        factor_dim = 2

    with pytest.raises(TypeError, match=r"domain must provide 'action_scale', 'action_table', 'dependency'.*"
                                        r"FactoredDomain.*got Partial"):
        resolve_domain(Partial())
    with pytest.raises(TypeError, match="my_domain must provide .*'at_goal'.*EvaluationDomain"):
        resolve_domain(Partial(), protocols.EvaluationDomain, name="my_domain")


def test_every_entry_point_refuses_a_domain_without_its_members():
    from mtfactors import collect_uniform
    from mtfactors.models import MTFactors, STFactors
    from mtfactors.planning import FittedQ, RandomPolicy, evaluate

    bare = object()
    calls = [
        (lambda: collect_uniform(10, domain=bare), "CollectingDomain"),
        (lambda: RandomPolicy(bare), "PlanningDomain"),
        (lambda: evaluate(RandomPolicy(), 1, domain=bare), "EvaluationDomain"),
        (lambda: FittedQ(n_samples=10).fit(LakeCrossing(), domain=bare), "AgentDomain"),
        (lambda: FittedQ(n_samples=10).fit(bare), "AgentModel"),
    ]
    for call, protocol in calls:
        with pytest.raises(TypeError, match=protocol):
            call()
    data = collect_uniform(50, random_state=0)
    for cls in (STFactors, MTFactors):
        with pytest.raises(TypeError, match="FactoredDomain"):
            cls(bare).fit(data)


def test_domain_from_config_rebuilds_the_lake_and_refuses_others():
    lake = LakeCrossing(LakeParams(radius=9.0))
    rebuilt = domain_from_config(lake.to_config())
    assert rebuilt.params == lake.params
    np.testing.assert_array_equal(rebuilt.object_types, lake.object_types)
    known = r"\['beads', 'herding', 'highway', 'kuhn', 'lake', 'poker'\]"
    with pytest.raises(ValueError, match=r"data\.npz: a domain config of " + known + r".*got domain 'pond'"):
        domain_from_config({"domain": "pond"}, source="data.npz")
    with pytest.raises(ValueError, match="got domain 'list'"):
        domain_from_config([1, 2])
    with pytest.raises(ValueError, match="invalid lake config"):
        domain_from_config({"domain": "lake", "params": {"gamma": 2.0}})


def test_domain_from_config_rebuilds_the_beads():
    from mtfactors.envs import BeadsOnAWire

    beads = BeadsOnAWire(n_objects_per_type=(3, 4), shuffle_seed=2)
    rebuilt = domain_from_config(beads.to_config())
    assert isinstance(rebuilt, BeadsOnAWire) and rebuilt.to_config() == beads.to_config()
    np.testing.assert_array_equal(rebuilt.object_types, beads.object_types)
    with pytest.raises(ValueError, match="invalid beads config"):
        domain_from_config({**beads.to_config(), "radius": -1.0})


def test_entry_points_given_no_domain_take_the_model_s_or_the_policy_s():
    from mtfactors import collect_uniform
    from mtfactors.domain import AgentDomain, PlanningDomain
    from mtfactors.envs import BeadsOnAWire, domain_of
    from mtfactors.models import STFactors
    from mtfactors.planning import FittedQ, LookaheadPolicy, evaluate

    beads = BeadsOnAWire()
    model = STFactors(beads).fit(collect_uniform(300, random_state=0, domain=beads))
    assert domain_of(model, AgentDomain) is beads  # a learned model's own domain
    assert domain_of(beads, PlanningDomain) is beads  # a simulator is its own domain
    assert domain_of(object(), PlanningDomain) is None  # then the resolver gives the lake
    settings = dict(n_samples=2000, n_iterations=2, n_estimators=2, min_samples_leaf=5, random_state=4)
    implicit = FittedQ(**settings).fit(model)
    explicit = FittedQ(**settings).fit(model, domain=beads)
    states = beads.sample_uniform(0, (50,))[:, 0]
    np.testing.assert_array_equal(implicit.q_values(states), explicit.q_values(states))  # same seed, same Q
    policy = LookaheadPolicy(model, implicit, depth=1, n_rollouts=1)
    assert policy.domain is beads
    first = evaluate(policy, n_episodes=2, max_steps=3, random_state=0)
    second = evaluate(policy, n_episodes=2, max_steps=3, random_state=0, domain=beads)
    np.testing.assert_array_equal(first["returns"], second["returns"])
