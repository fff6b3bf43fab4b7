"""The safety-filter wrapper between any policy and ``prevlane/LaneKeeping-v0``."""

from __future__ import annotations

from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
from prevlane.controllers.compositions import make_composition

import prevlane.envs as penvs
from prevlane import INTERVENTION_TOL, PreviewCBF, SafetyFilter
from prevlane.errors import ConfigurationError
from prevlane.plants.bicycle import lateral_system
from tests.envs.envs_helpers import run_episode

Y_MAX = 0.6
#: Sampled-data margin allowed on |y| at the control instants (the lane-keeping tests' 1e-4).
TOL = 1e-4


def random_policy(seed: int, u_max: float):
    rng = np.random.default_rng(seed)
    return lambda obs: rng.uniform(-u_max, u_max, size=1)


@pytest.mark.parametrize("seed", [0, 1])
def test_random_policy_stays_in_the_lane_where_feasible(seed: int) -> None:
    """A random steering policy: alone it leaves the road; through the Prev-CBF wrapper it stays
    within |y| <= y_max at every step where the filter is feasible (here: all of them)."""
    u_max = 0.18
    alone = run_episode(
        gym.make(penvs.ENV_ID, config={"u_max": u_max}), random_policy(seed, u_max), seed=seed
    )
    assert alone["terminated"]  # off the road
    env = penvs.SafetyFilterWrapper(gym.make(penvs.ENV_ID, config={"u_max": u_max}), "prev")
    episode = run_episode(env, random_policy(seed, u_max), seed=seed)
    infos = episode["infos"][1:]
    ys = np.array([i["y"] for i in infos])
    feasible = np.array([i["feasible"] for i in infos])
    assert episode["truncated"] and not episode["terminated"]
    assert feasible.all()
    assert np.max(np.abs(ys[feasible])) <= Y_MAX + TOL
    intervened = np.array([i["intervened"] for i in infos])
    assert 0.05 < intervened.mean() < 0.9


def test_info_reports_what_the_filter_changed() -> None:
    u_max = 0.18
    env = penvs.SafetyFilterWrapper(gym.make(penvs.ENV_ID, config={"u_max": u_max}), "prev")
    policy = random_policy(3, 0.3)  # also outside the box: saturation is not an intervention
    obs, info = env.reset(seed=0)
    assert info["filter"] == "prev"
    seen = set()
    for _ in range(600):
        action = policy(obs)
        obs, _, terminated, truncated, info = env.step(action)
        for key in penvs.FILTER_INFO_KEYS:
            assert key in info
        assert info["filter"] == "prev" and info["u_legacy"] == action[0]
        assert info["status"] == "ok" and info["feasible"] is True
        assert info["h"] == min(info["h_up"], info["h_lo"])
        saturated = float(np.clip(action[0], -u_max, u_max))
        assert abs(info["u"]) <= u_max
        if info["intervened"]:
            assert abs(info["u"] - saturated) > INTERVENTION_TOL
        else:
            assert abs(info["u"] - saturated) <= INTERVENTION_TOL
        assert info["filter_time"] > 0.0 and info["stopping_time"] >= 0.0
        result = env.last_result
        assert float(result.u[0]) == info["u"]
        seen.add(bool(info["intervened"]))
        assert not (terminated or truncated)
    assert seen == {True, False}


class _TwoSteps(gym.Wrapper):
    """Two environment steps per call with the same action, as frame-skipping wrappers do."""

    def step(self, action):
        self.env.step(action)
        return self.env.step(action)


def test_the_wrapper_adds_its_own_info() -> None:
    """The filter's fields in ``info`` come from the wrapper's own ``step``, whatever lies between
    it and the environment (here a wrapper that steps twice); the scene draws the same fields, and
    the environment's own ``info`` does not have them."""
    env = penvs.SafetyFilterWrapper(_TwoSteps(gym.make(penvs.ENV_ID)), "prev")
    base = env.unwrapped
    _, info = env.reset(seed=0)
    assert info["filter"] == "prev" and base.scene().filter_info.get("filter") is None
    _, _, _, _, info = env.step(np.array([0.05]))
    result = env.last_result
    assert info["filter"] == "prev" and info["u_legacy"] == 0.05
    assert info["intervened"] is result.intervened and info["status"] == result.status.value
    assert info["h"] == min(info["h_up"], info["h_lo"]) == min(result.h_up, result.h_lo)
    drawn = base.scene().filter_info
    assert drawn == {key: info[key] for key in penvs.FILTER_INFO_KEYS}
    *_, own = base.step(np.array([0.0]))
    assert not set(penvs.FILTER_INFO_KEYS) & set(own)
    base.reset(seed=0)  # an episode not reset by the wrapper draws no filter
    assert base.scene().filter_info == {}


def test_standard_and_continuous_filters() -> None:
    base = gym.make(penvs.ENV_ID, config={"u_max": 0.5})
    std = penvs.SafetyFilterWrapper(base, "standard", a_max=2.0)
    assert std.a_max == 2.0
    episode = run_episode(std, random_policy(0, 0.5), seed=0)
    ys = np.array([i["y"] for i in episode["infos"][1:]])
    assert episode["truncated"] and np.max(np.abs(ys)) <= Y_MAX + 1e-3
    params = base.unwrapped.params
    std = penvs.SafetyFilterWrapper(gym.make(penvs.ENV_ID), "standard", f0_max=1000.0)
    assert std.a_max == pytest.approx((params.Cf * 0.18 - 1000.0) / params.M)
    ct = penvs.SafetyFilterWrapper(gym.make(penvs.ENV_ID), "prev-ct", u_max=0.15)
    assert ct.u_max == 0.15 and ct.label.startswith("Prev-CBF (continuous")
    obs, _ = ct.reset(seed=0)
    *_, info = ct.step(np.array([0.0]))
    assert info["filter"] == "prev-ct"


def test_bad_wrapper_arguments() -> None:
    env = gym.make(penvs.ENV_ID)
    with pytest.raises(ConfigurationError, match="did you mean 'prev'"):
        penvs.SafetyFilterWrapper(env, "prevv")
    with pytest.raises(ConfigurationError, match="a_max"):
        penvs.SafetyFilterWrapper(env, "standard")
    with pytest.raises(ConfigurationError, match="only"):
        penvs.SafetyFilterWrapper(env, "prev", a_max=1.0)
    with pytest.raises(ConfigurationError, match="u_max"):
        penvs.SafetyFilterWrapper(env, "prev", u_max=0.5)
    with pytest.raises(ConfigurationError, match="LaneKeepingEnv"):
        penvs.SafetyFilterWrapper(gym.make("CartPole-v1"), "prev")
    wrapped = penvs.SafetyFilterWrapper(env, "prev")
    wrapped.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        wrapped.step(np.zeros(3))


def test_filter_instance_must_match_the_control_period() -> None:
    """A sampled-data Prev-CBF built for another period than the env's ``dt`` is rejected by the
    env and by the wrapper, naming both periods; one built for ``dt`` filters like ``"prev"``."""
    env = gym.make(penvs.ENV_ID)  # dt = 10 ms
    base = env.unwrapped
    wrong = make_composition("prev", base.system, base.params, 0.18, period=0.02).safety_filter
    message = r"period = 0\.02 s .* control period dt = 0\.01 s"
    with pytest.raises(ConfigurationError, match=message):
        base.check_filter(wrong)
    with pytest.raises(ConfigurationError, match=message):
        penvs.SafetyFilterWrapper(env, wrong)
    slow = gym.make(penvs.ENV_ID, dt=0.02).unwrapped
    right = make_composition("prev", None, base.params, 0.18, period=0.01).safety_filter
    with pytest.raises(ConfigurationError, match=r"period = 0\.01 s .* dt = 0\.02 s"):
        slow.check_filter(right)
    base.check_filter(right)  # its own LinearSystem instance, the same model
    by_instance = run_episode(
        penvs.SafetyFilterWrapper(gym.make(penvs.ENV_ID), right), random_policy(0, 0.18), seed=0
    )
    by_name = run_episode(
        penvs.SafetyFilterWrapper(gym.make(penvs.ENV_ID), "prev"), random_policy(0, 0.18), seed=0
    )
    np.testing.assert_array_equal(by_instance["obs"], by_name["obs"])


def test_filter_instance_must_fit_the_env() -> None:
    base = gym.make(penvs.ENV_ID).unwrapped
    other = lateral_system(replace(base.params, v0=25.0))
    with pytest.raises(ConfigurationError, match="model"):
        base.check_filter(SafetyFilter(PreviewCBF(other, 0.6, 0.18)))
    with pytest.raises(ConfigurationError, match=r"u_max = 0\.3 .* 0\.18"):
        base.check_filter(SafetyFilter(PreviewCBF(base.system, 0.6, 0.3)))
    with pytest.raises(ConfigurationError, match="SafetyFilter"):
        base.check_filter(PreviewCBF(base.system, 0.6, 0.18))


def test_wrapper_numbers() -> None:
    """numpy numbers are accepted at the value they print as; bool and strings are not."""
    env = gym.make(penvs.ENV_ID)
    assert penvs.SafetyFilterWrapper(env, "prev", u_max=np.float32(0.18)).u_max == 0.18
    assert penvs.SafetyFilterWrapper(env, "standard", a_max=np.int64(2)).a_max == 2.0
    for bad in (True, "0.1"):
        with pytest.raises(ConfigurationError, match="u_max must be a number"):
            penvs.SafetyFilterWrapper(env, "prev", u_max=bad)
    with pytest.raises(ConfigurationError, match="f0_max must be a finite number"):
        penvs.SafetyFilterWrapper(env, "standard", f0_max="1000")


def test_the_mpc_filter_wraps_the_env():
    """``mpc`` by name: the wrapper labels its steps ``mpc`` and keeps the car in the band under
    a policy that steers out."""
    env = penvs.SafetyFilterWrapper(gym.make(penvs.ENV_ID, duration=1.0), "mpc")
    env.reset(seed=0)
    worst = 0.0
    for _ in range(60):
        _, _, terminated, truncated, info = env.step(np.array([0.2]))
        worst = max(worst, abs(env.unwrapped.state[0]))
        assert info["filter"] == "mpc"
        if terminated or truncated:
            break
    assert info["intervened"]
    assert worst <= env.unwrapped.y_max + 1e-6
