"""``prevlane/LaneKeeping-v0``: registration, gymnasium's checker, spaces, dynamics, episodes,
determinism and configuration errors."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.utils.passive_env_checker import env_render_passive_checker
from prevlane.controllers.compositions import COMPOSITIONS
from prevlane.experiments.lane_keeping import ROAD_DEFAULTS as EXPERIMENT_ROAD_DEFAULTS

import prevlane.envs as penvs
from prevlane.envs.config import ROAD_DEFAULTS, LaneKeepingConfig
from prevlane.errors import ConfigurationError, PrevlaneRuntimeError, UnknownKeyError
from prevlane.plants.bicycle import LateralState
from tests.envs.envs_helpers import run_episode  # noqa: E402

ENV_ID = penvs.ENV_ID
REPO = Path(__file__).resolve().parents[2]
CHECKER_NOISE = pytest.mark.filterwarnings(
    "ignore:.*Box observation space (minimum|maximum) value is.*:UserWarning",
    "ignore:.*symmetric and normalized.*:UserWarning",
)


def test_registered_on_import() -> None:
    assert ENV_ID in gym.registry
    env = gym.make(ENV_ID, render_mode="rgb_array", config={"u_max": 0.1})
    assert env.spec.id == ENV_ID
    assert isinstance(env.unwrapped, penvs.LaneKeepingEnv)
    assert env.unwrapped.u_max == 0.1
    penvs.register_envs()  # idempotent
    env.close()


def test_make_in_a_fresh_interpreter() -> None:
    """gymnasium 1.x loads no plugins: in an interpreter that has not imported prevlane, the
    documented id ``"prevlane.envs:prevlane/LaneKeeping-v0"`` imports the module that registers
    the environment, and the plain id works from then on."""
    code = (
        "import sys, gymnasium as gym\n"
        "assert not any(m.split('.')[0] == 'prevlane' for m in sys.modules)\n"
        "env = gym.make('prevlane.envs:prevlane/LaneKeeping-v0', config={'u_max': 0.1})\n"
        "again = gym.make('prevlane/LaneKeeping-v0')\n"
        "print(type(env.unwrapped).__name__, env.unwrapped.u_max, env.spec.id, again.spec.id)\n"
    )
    environ = dict(os.environ)
    environ["PYTHONPATH"] = os.pathsep.join([str(REPO), environ.get("PYTHONPATH", "")])
    proc = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env=environ,
        cwd=REPO,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["LaneKeepingEnv", "0.1", ENV_ID, ENV_ID]


def test_config_keys_as_keyword_arguments() -> None:
    """``gym.make(id, u_max=0.1)``: every config key is also a keyword argument; with a
    ``config`` mapping the two are merged, the keyword winning."""
    env = gym.make(ENV_ID, u_max=0.1, dt=0.02)
    base = env.unwrapped
    assert base.u_max == 0.1 and base.dt == 0.02 and base.config.u_max == 0.1
    np.testing.assert_array_equal(env.action_space.high, [0.1])
    env = gym.make(ENV_ID, config={"u_max": 0.1, "v0": 15.0}, u_max=0.2)
    assert env.unwrapped.u_max == 0.2 and env.unwrapped.v0 == 15.0
    env = penvs.LaneKeepingEnv(config=LaneKeepingConfig(v0=15.0), duration=2.0)
    assert env.v0 == 15.0 and env.n_steps == 200
    with pytest.raises(UnknownKeyError, match=r"'u_maxx' \(did you mean 'u_max'\?\)"):
        gym.make(ENV_ID, u_maxx=0.1)
    with pytest.raises(ConfigurationError, match=r"config\['u_max'\] must be > 0"):
        gym.make(ENV_ID, config={"u_max": 0.1}, u_max=-1.0)


@pytest.mark.parametrize(
    ("key", "value", "expected"),
    [
        ("v0", np.float32(20.0), 20.0),
        ("u_max", np.float32(0.18), 0.18),
        ("y_max", np.float16(0.6), 0.6),
        ("dt", np.float32(0.01), 0.01),
        ("preview_step", np.float32(0.01), 0.01),
        ("preview_horizon", np.int64(3), 3.0),
        ("duration", np.int32(2), 2.0),
        ("initial_offset", np.float32(0.1), 0.1),
        ("off_road_penalty", np.int16(10), 10.0),
        ("trail", np.float32(2.5), 2.5),
        ("scaling", np.float64(8.0), 8.0),
        ("camera_lead", np.int8(5), 5.0),
        ("road_seed", np.uint32(3), 3),
        ("lanes", np.int64(2), 2),
        ("screen_width", np.int16(320), 320),
        ("screen_height", np.uint16(240), 240),
        ("initial_state", np.array([0.1, 0.0, 0.0, 0.0], np.float32), (0.1, 0.0, 0.0, 0.0)),
        ("traffic_speed", np.array([0.7, 0.9], np.float32), (0.7, 0.9)),
        ("vehicle", {"M": np.int64(1500), "Cf": np.float32(80000.0)}, {"M": 1500.0, "Cf": 80000.0}),
    ],
)
def test_numpy_scalars_in_the_config(key, value, expected) -> None:
    """numpy numbers are taken at the value they print as (a float32 0.01 is 0.01 s, which
    divides the preview horizon, not 0.009999999776 s)."""
    env = penvs.LaneKeepingEnv(config={key: value}, render_mode="rgb_array")
    got = getattr(env.config, key)
    assert (dict(got) if key == "vehicle" else got) == expected
    assert type(got) is type(expected) or key == "vehicle"
    env.reset(seed=0)
    env.step(np.array([0.0]))


@pytest.mark.parametrize("value", [True, np.bool_(True), "0.1", None])
def test_non_numbers_in_the_config_are_rejected(value) -> None:
    with pytest.raises(ConfigurationError, match=r"config\['u_max'\] must be a number"):
        penvs.LaneKeepingEnv(config={"u_max": value})


@CHECKER_NOISE
@pytest.mark.parametrize(
    "config",
    [None, {"lanes": 3, "traffic": 4}, {"road": "random", "initial_offset": 0.3}],
    ids=["default", "traffic", "random-road"],
)
def test_check_env(config) -> None:
    """gymnasium's checker; its render part makes the env in every declared mode, and ``human``
    needs a display: that part runs here for ``rgb_array`` and, with every mode, under Xvfb in
    ``test_human_rendering.py``."""
    env = gym.make(ENV_ID, render_mode="rgb_array", config=config)
    check_env(env.unwrapped, skip_render_check=True)
    env_render_passive_checker(env.unwrapped)
    env.close()


def test_road_defaults_match_the_experiment() -> None:
    assert {k: dict(v) for k, v in ROAD_DEFAULTS.items()} == {
        k: dict(v) for k, v in EXPERIMENT_ROAD_DEFAULTS.items()
    }
    env = penvs.LaneKeepingEnv()
    from prevlane.experiments.lane_keeping import LaneKeepingExperiment

    assert env.road_geometry == LaneKeepingExperiment().road_geometry
    assert env.n_steps == LaneKeepingExperiment().config().n_steps


def test_spaces_and_observation_layout() -> None:
    env = penvs.LaneKeepingEnv(config={"u_max": 0.2, "initial_state": [0.1, 0.0, 0.01, 0.0]})
    n = env.grid.n_samples
    assert n == 301
    assert env.observation_space.shape == (4 + n,)
    assert env.observation_space.dtype == np.float64
    assert env.action_space.shape == (1,)
    np.testing.assert_array_equal(env.action_space.low, [-0.2])
    np.testing.assert_array_equal(env.action_space.high, [0.2])
    obs, info = env.reset(seed=0)
    np.testing.assert_array_equal(obs[:4], [0.1, 0.0, 0.01, 0.0])
    for _ in range(250):  # into the first curve
        obs, *_ = env.step(np.array([0.0]))
    x, preview = env.decode(obs)
    np.testing.assert_array_equal(x, env.state)
    s = env.s
    kappa = env.road_geometry.curvature(s + env.v0 * env.grid.times)
    np.testing.assert_allclose(obs[4:], kappa, rtol=0, atol=1e-15)
    assert np.max(np.abs(kappa)) > 0.0
    np.testing.assert_allclose(preview.values[:, 0], env.v0 * obs[4:], rtol=0, atol=0)
    np.testing.assert_array_equal(preview.values, env.preview.values)
    assert info["u"] is None and info["t"] == 0.0


def test_pose_of_the_ego_in_the_scene() -> None:
    env = penvs.LaneKeepingEnv(config={"initial_state": [0.3, 0.0, 0.01, 0.0]})
    env.reset(seed=0)
    for _ in range(120):
        *_, terminated, _, _ = env.step(np.array([0.002]))
        assert not terminated
    road = env.road_geometry
    y, psi = env.state[LateralState.Y], env.state[LateralState.PSI]
    x_pos, y_pos = road.position(env.s, y)
    np.testing.assert_allclose(env.vehicle.position, [x_pos, -y_pos], atol=1e-12)
    assert env.vehicle.heading == pytest.approx(-(road.heading(env.s) + psi), abs=1e-12)
    assert env.vehicle.speed == env.v0
    # highway-env's own lane geometry sees the same offset (its lateral points right)
    s_lane, lat_lane = env.vehicle.lane.local_coordinates(env.vehicle.position)
    assert s_lane == pytest.approx(env.s, abs=1e-6)
    assert lat_lane == pytest.approx(-y, abs=1e-9)


@pytest.mark.parametrize("name", ["prev", "none", "standard", "prev-ct"])
def test_trajectory_equals_the_experiment_runner(name, experiment, lqr_policy) -> None:
    """Same road, seed and filter: the env driven by the LQR (through the wrapper) reproduces
    ``LaneKeepingExperiment.run_trajectory`` to 1e-12 in y(t) and u(t)."""
    u_max = 0.18
    reference = experiment.run_trajectory(name, u_max)
    env = gym.make(ENV_ID, config={"road": experiment.road_geometry, "u_max": u_max})
    if name == "standard":
        env = penvs.SafetyFilterWrapper(env, "standard", f0_max=experiment.f0_max)
    elif name != "none":
        env = penvs.SafetyFilterWrapper(env, name, alpha=experiment.alpha)
    episode = run_episode(env, lqr_policy(env), seed=0)
    ys = episode["obs"][:-1, LateralState.Y]
    us = np.array([info["u"] for info in episode["infos"][1:]])
    assert episode["truncated"] and not episode["terminated"]
    assert ys.shape == reference.y.shape
    np.testing.assert_allclose(ys, reference.y, rtol=0, atol=1e-12)
    np.testing.assert_allclose(us, reference.u[:, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(episode["obs"][-1, :4], reference.x[-1], rtol=0, atol=1e-12)
    if name != "none":
        intervened = np.array([info["intervened"] for info in episode["infos"][1:]])
        np.testing.assert_array_equal(intervened, reference.intervened)
        h_up = np.array([info["h_up"] for info in episode["infos"][1:]])
        np.testing.assert_allclose(h_up, reference.h_up, rtol=0, atol=1e-12)
    assert name in COMPOSITIONS


def _random_episode(config, seed, action_seed=0, steps=None):
    env = penvs.LaneKeepingEnv(config=config)
    rng = np.random.default_rng(action_seed)
    obs, info = env.reset(seed=seed)
    out = [obs]
    positions = [env.road.vehicles[i].position.copy() for i in range(len(env.road.vehicles))]
    k = 0
    while True:
        obs, reward, terminated, truncated, info = env.step(rng.uniform(-0.05, 0.05, size=1))
        out.append(np.append(obs, reward))
        k += 1
        if terminated or truncated or (steps is not None and k >= steps):
            break
    positions += [v.position.copy() for v in env.road.vehicles]
    return out, positions


def _same(a, b) -> bool:
    return len(a) == len(b) and all(np.array_equal(p, q) for p, q in zip(a, b, strict=True))


def test_same_seed_same_episode() -> None:
    """Random road (drawn from the episode seed), random start offset and traffic."""
    config = {"road": "random", "initial_offset": 0.4, "lanes": 2, "traffic": 3}
    a, pos_a = _random_episode(config, seed=7, steps=300)
    b, pos_b = _random_episode(config, seed=7, steps=300)
    assert _same(a, b) and _same(pos_a, pos_b)
    c, pos_c = _random_episode(config, seed=8, steps=300)
    assert not _same(a, c)
    # reset with the same seed on one env gives the same episode again
    env = penvs.LaneKeepingEnv(config=config)
    first, _ = env.reset(seed=3)
    road = env.road_geometry
    env.step(np.array([0.01]))
    again, _ = env.reset(seed=3)
    np.testing.assert_array_equal(first, again)
    assert env.road_geometry == road


def test_reward_termination_and_truncation() -> None:
    env = penvs.LaneKeepingEnv(config={"duration": 0.5})
    obs, _ = env.reset(seed=0)
    rewards = []
    for k in range(50):
        obs, reward, terminated, truncated, info = env.step(np.array([0.02]))
        y = obs[0]
        assert reward == pytest.approx(1.0 - (y / env.y_max) ** 2)
        assert not terminated
        assert truncated == (k == 49)
        rewards.append(reward)
    assert info["t"] == pytest.approx(0.5) and info["s"] == pytest.approx(10.0)
    with pytest.raises(PrevlaneRuntimeError, match="reset"):
        env.step(np.array([0.0]))
    # leaving the road: terminated, with the penalty
    env = penvs.LaneKeepingEnv(config={"initial_state": [1.5, 1.0, 0.0, 0.0], "u_max": 0.5})
    env.reset(seed=0)
    for _ in range(200):
        obs, reward, terminated, truncated, info = env.step(np.array([0.5]))
        if terminated:
            break
    assert terminated and not truncated and info["off_road"]
    assert obs[0] > env.road_geometry.lane_width / 2
    assert reward == pytest.approx(1.0 - (obs[0] / env.y_max) ** 2 - 10.0)


def test_actions_are_clipped_and_checked() -> None:
    env = penvs.LaneKeepingEnv(config={"u_max": 0.1})
    env.reset(seed=0)
    *_, info = env.step(np.array([3.0]))
    assert info["u"] == 0.1
    *_, info = env.step([-3.0])
    assert info["u"] == -0.1
    with pytest.raises(ValueError, match=r"shape \(1,\)"):
        env.step(np.zeros(2))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([math.nan]))


def test_info_without_wrapper() -> None:
    env = penvs.LaneKeepingEnv()
    _, info = env.reset(seed=0)
    *_, info = env.step(np.array([0.0]))
    assert not set(penvs.FILTER_INFO_KEYS) & set(info)  # the wrapper's keys are the wrapper's
    assert {"t", "s", "y", "u", "r_d", "off_road", "crashed"} <= set(info)


def test_unknown_config_key_lists_valid_keys() -> None:
    with pytest.raises(UnknownKeyError) as exc:
        gym.make(ENV_ID, config={"u_maxx": 0.2, "preview_horizn": 2.0})
    message = str(exc.value)
    assert "'u_maxx' (did you mean 'u_max'?)" in message
    assert "'preview_horizn' (did you mean 'preview_horizon'?)" in message
    for key in ("v0", "u_max", "road", "traffic", "preview_horizon"):
        assert key in message
    with pytest.raises(UnknownKeyError, match="'Mass'"):
        penvs.LaneKeepingEnv(config={"vehicle": {"Mass": 1.0}})
    with pytest.raises(UnknownKeyError, match="initial_stat"):
        penvs.LaneKeepingEnv().reset(options={"initial_stat": [0, 0, 0, 0]})


@pytest.mark.parametrize(
    ("config", "key"),
    [
        ({"v0": -1.0}, "v0"),
        ({"u_max": "big"}, "u_max"),
        ({"dt": 0.0}, "dt"),
        ({"road": "s-curv"}, "road"),
        ({"traffic": 2}, "traffic"),
        ({"lanes": 0}, "lanes"),
        ({"traffic": -1}, "traffic"),
        ({"initial_state": [0.0, 1.0]}, "initial_state"),
        ({"screen_width": 641}, "screen_width"),
        ({"preview_step": 4.0}, "preview_step"),
        ({"overlays": 1}, "overlays"),
        ({"road_file": "x.json", "road_seed": 3}, "road_file"),
    ],
)
def test_bad_values_name_the_key(config, key) -> None:
    with pytest.raises(ConfigurationError, match=key):
        penvs.LaneKeepingEnv(config=config)


def test_config_object_and_dict() -> None:
    config = LaneKeepingConfig.from_mapping({"v0": 15.0, "vehicle": {"M": 1500.0}})
    env = penvs.LaneKeepingEnv(config=config)
    assert env.params.v0 == 15.0 and env.params.M == 1500.0
    assert config.to_dict()["vehicle"] == {"M": 1500.0}
    assert set(config.to_dict()) == set(LaneKeepingConfig.keys())


def test_bad_road_parameters_are_reported() -> None:
    with pytest.raises(ConfigurationError, match="radius"):
        penvs.LaneKeepingEnv(config={"road_params": {"radius": -3.0}})
    with pytest.raises(ConfigurationError, match="render_mode"):
        penvs.LaneKeepingEnv(render_mode="ansi")


def test_road_file(tmp_path) -> None:
    from prevlane.roads import arc, save_road

    path = save_road(
        arc(radius=60.0, angle=1.0, transition_length=20.0, lead_in=20.0), tmp_path / "r.json"
    )
    env = penvs.LaneKeepingEnv(config={"road_file": str(path), "lanes": 2})
    env.reset(seed=0)
    assert env.road_geometry.n_lanes == 2
    assert env.road_geometry.profile.max_abs_curvature == pytest.approx(1 / 60.0)
