"""The native vector environment (``gym.make_vec(..., vectorization_mode="vector_entry_point")``,
:class:`prevlane.envs.vector.LaneKeepingVectorEnv`) equals gymnasium's SyncVectorEnv over N
single environments step for step, autoresets included; bad arguments fail with one line."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

from prevlane.envs import ENV_ID, SafetyFilterWrapper
from prevlane.envs.vector import LaneKeepingVectorEnv
from prevlane.errors import ConfigurationError, ShapeError

N = 4
#: Random roads, a random initial offset and short episodes: several autoresets in a test.
KEYS = {"road": "random", "duration": 1.5, "initial_offset": 0.4, "u_max": 0.18}
#: Info keys whose values are timings (not comparable between two executions).
TIMING_KEYS = {"filter_time", "_filter_time"}


def _sync(keys, flt=None, n=N):
    def make():
        env = gym.make(ENV_ID, **keys)
        return env if flt is None else SafetyFilterWrapper(env, flt)

    return gym.vector.SyncVectorEnv([make for _ in range(n)])


def _actions(rng, n=N):
    """Small random steering, except episode 0, which steers hard left: off the road within the
    episode (terminated), while the others reach its end (truncated)."""
    a = rng.uniform(-0.02, 0.02, (n, 1))
    a[0] = 0.15
    return a


def _assert_same_infos(got, want):
    assert set(got) == set(want)
    for key in set(got) - TIMING_KEYS:
        a, b = got[key], want[key]
        if a.dtype.kind == "f":
            np.testing.assert_array_equal(a, b, err_msg=key)
        else:
            assert list(a) == list(b), key


def _run_both(vec, sync, steps, seed=3):
    """Step both with the same actions; return (terminations, truncations, interventions)
    seen."""
    obs_v, info_v = vec.reset(seed=seed)
    obs_s, info_s = sync.reset(seed=seed)
    np.testing.assert_array_equal(obs_v, obs_s)
    _assert_same_infos(info_v, info_s)
    rng = np.random.default_rng(seed)
    ended = [0, 0, 0]
    for _ in range(steps):
        actions = _actions(rng, vec.num_envs)
        got, want = vec.step(actions), sync.step(actions)
        for a, b in zip(got[:4], want[:4], strict=True):
            np.testing.assert_array_equal(a, b)
        _assert_same_infos(got[4], want[4])
        ended[0] += int(got[2].sum())
        ended[1] += int(got[3].sum())
        if "intervened" in got[4]:
            ended[2] += int(np.sum(got[4]["intervened"][got[4]["_intervened"]] == True))  # noqa: E712
    return ended


def test_equals_sync_vector_env_step_for_step():
    vec = gym.make_vec(ENV_ID, num_envs=N, vectorization_mode="vector_entry_point", **KEYS)
    assert isinstance(vec.unwrapped, LaneKeepingVectorEnv)
    assert vec.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    assert vec.unwrapped.batch.vectorised  # no filter: the policy's action clipped, batched
    terminated, truncated, _ = _run_both(vec, _sync(KEYS), steps=400)
    assert terminated > 0 and truncated > 0  # both ends of an episode, then autoresets


def test_equals_wrapped_envs_with_the_prev_filter():
    """With ``prev`` the batch steps on its vectorised path (one filter call for all rows,
    the observations, rewards and info as arrays) and still equals the wrapped envs."""
    vec = LaneKeepingVectorEnv(N, filter="prev", **KEYS)
    assert vec.batch.vectorised
    _, truncated, intervened = _run_both(vec, _sync(KEYS, "prev"), steps=200)
    assert truncated > 0 and intervened > 0  # the filter held episode 0 on the road
    assert vec.batch.vectorised
    info = vec.step(np.zeros((N, 1)))[4]
    assert set(info["filter"][info["_filter"]]) <= {"prev"}


def test_equals_wrapped_envs_with_a_preview_error_stepped_row_by_row():
    """An observed preview error is not on the vectorised path: the rows step one by one."""
    keys = {**KEYS, "curvature_bound": 0.05, "preview_error": 0.002}
    vec = LaneKeepingVectorEnv(N, filter="prev", **keys)
    assert not vec.batch.vectorised
    _, truncated, intervened = _run_both(vec, _sync(keys, "prev"), steps=200)
    assert truncated > 0 and intervened > 0


def test_equals_wrapped_envs_with_a_delay_aware_filter():
    """The filter of each row sits in the batch's loop, which gives a delay-aware barrier the
    inputs in flight, as the wrapper does."""
    keys = {**KEYS, "input_delay": 0.05, "curvature_bound": 0.05, "preview_error": 0.002}
    vec = LaneKeepingVectorEnv(3, filter="prev", **keys)
    _, _, intervened = _run_both(vec, _sync(keys, "prev", n=3), steps=150)
    assert intervened > 0


def test_equals_sync_with_an_input_delay():
    keys = {**KEYS, "input_delay": 0.03}
    vec = LaneKeepingVectorEnv(2, **keys)
    _run_both(vec, _sync(keys, n=2), steps=200)


def test_make_vec_defaults_to_the_native_env_and_sync_stays_available():
    native = gym.make_vec(ENV_ID, num_envs=2, u_max=0.18)
    assert isinstance(native.unwrapped, LaneKeepingVectorEnv)
    sync = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="sync", u_max=0.18)
    assert isinstance(sync, gym.vector.SyncVectorEnv)
    assert native.observation_space == sync.observation_space
    assert native.action_space == sync.action_space


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        ({"num_envs": 0}, ("num_envs", "got 0")),
        ({"num_envs": 2, "render_mode": "rgb_array"}, ("render_mode", "sync")),
        ({"num_envs": 2, "traffic": 2, "lanes": 3}, ("traffic", "sync")),
        ({"num_envs": 2, "departure_warning": True}, ("departure_warning", "sync")),
        ({"num_envs": 2, "plant": "st"}, ("plant", "'st'", "linear bicycle only", "sync")),
        ({"num_envs": 2, "filter_options": {"u_max": 0.1}}, ("filter_options", "filter")),
    ],
)
def test_unsupported_arguments_raise_one_line(kwargs, words):
    with pytest.raises(ConfigurationError) as info:
        LaneKeepingVectorEnv(**kwargs)
    message = str(info.value)
    assert "\n" not in message and all(w in message for w in words), message


def test_bad_actions_and_seeds_raise_one_line():
    vec = LaneKeepingVectorEnv(2, u_max=0.18, duration=1.0)
    vec.reset(seed=0)
    with pytest.raises(ShapeError) as info:
        vec.step(np.zeros((3, 1)))
    assert "actions" in str(info.value) and "(2, 1)" in str(info.value)
    with pytest.raises(ConfigurationError) as info:
        vec.reset(seed=[1, 2, 3])
    assert "seed" in str(info.value) and "got 3" in str(info.value)


def test_vector_api_spaces_dtypes_and_seeding():
    """What gymnasium's VectorEnv API promises: batched spaces that hold the observations,
    float64 rewards, bool flags, and the same episodes again for the same seed."""
    vec = LaneKeepingVectorEnv(3, **KEYS)
    assert vec.num_envs == 3 and vec.observation_space.shape == (3, 305)
    assert vec.single_action_space.shape == (1,) and vec.action_space.shape == (3, 1)
    obs, _ = vec.reset(seed=11)
    assert vec.observation_space.contains(obs)
    actions = vec.action_space.sample() * 0.1
    obs, rewards, terminated, truncated, _ = vec.step(actions)
    assert vec.observation_space.contains(obs)
    assert rewards.dtype == np.float64 and rewards.shape == (3,)
    assert terminated.dtype == np.bool_ and truncated.dtype == np.bool_
    again, _ = vec.reset(seed=11)
    np.testing.assert_array_equal(again, vec.reset(seed=11)[0])
    other, _ = vec.reset(seed=12)
    assert not np.array_equal(other[0], again[0])  # another road and offset
    vec.reset()  # unseeded
    vec.close()
