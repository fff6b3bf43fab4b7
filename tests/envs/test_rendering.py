"""Offscreen frames of the lane-keeping scene: not blank, the road where it should be, overlays.

Pixel statistics and colours at known world points, not golden images.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from prevlane.roads import make_road

import prevlane.envs as penvs
from prevlane.envs import rendering

REPO = Path(__file__).resolve().parents[2]
ROAD_COLOURS = {
    rendering.ASPHALT,
    rendering.PREVIEW,
    rendering.PREVIEW_TICK,
    rendering.MARKING,
    rendering.CORRIDOR,
    rendering.CORRIDOR_BAND,
    rendering.SHOULDER,
}


def colour(frame: np.ndarray, pixel: tuple[int, int]) -> tuple[int, int, int]:
    col, row = pixel
    return tuple(int(v) for v in frame[row, col])


def fraction(frame: np.ndarray, rgb: tuple[int, int, int]) -> float:
    return float(np.mean(np.all(frame == np.array(rgb, dtype=np.uint8), axis=-1)))


def make_env(**config):
    return gym.make(penvs.ENV_ID, render_mode="rgb_array", config=config)


def test_frame_is_not_blank_and_shows_the_road(lqr_policy) -> None:
    env = make_env(screen_width=640, screen_height=360, label="test")
    policy = lqr_policy(env)
    obs, _ = env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (360, 640, 3) and frame.dtype == np.uint8
    assert frame.std() > 20.0 and 30.0 < frame.mean() < 220.0
    assert fraction(frame, rendering.GRASS) > 0.2
    assert fraction(frame, rendering.ASPHALT) > 0.03
    assert fraction(frame, rendering.MARKING) > 0.002
    assert fraction(frame, rendering.PREVIEW) > 0.002
    assert fraction(frame, penvs.lane_keeping.EgoVehicle.color) > 0.001  # the ego
    first = frame.copy()
    for _ in range(50):
        obs, *_ = env.step(policy(obs))
    assert np.mean(env.render() != first) > 0.01  # the scene moves
    env.close()


def test_render_without_render_mode_returns_none() -> None:
    env = penvs.LaneKeepingEnv()
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render"):
        assert env.render() is None


def test_dummy_video_driver_still_gives_frames() -> None:
    """highway-env's viewer gives black frames with SDL_VIDEODRIVER=dummy; ours does not."""
    code = (
        "import json, gymnasium as gym, prevlane.envs as p\n"
        "env = gym.make(p.ENV_ID, render_mode='rgb_array', "
        "config={'screen_width': 320, 'screen_height': 240})\n"
        "env.reset(seed=0)\n"
        "f = env.render()\n"
        "print(json.dumps({'mean': float(f.mean()), 'std': float(f.std())}))\n"
    )
    environ = dict(os.environ, SDL_VIDEODRIVER="dummy")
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
    stats = json.loads(proc.stdout.strip().splitlines()[-1])
    assert stats["mean"] > 30.0 and stats["std"] > 20.0


def test_winding_road_is_drawn_under_and_ahead_of_the_ego() -> None:
    """A random road with sharp curves: at every sampled step the road surface is drawn under
    the ego and along the lane ahead, and grass beyond the shoulders (no chords)."""
    road = make_road("random", seed=5, length=500.0, design_speed=9.0)
    env = make_env(road=road, v0=10.0, screen_width=480, screen_height=360, hud=False)
    base = env.unwrapped
    env.reset(seed=0)
    renderer = base.renderer
    right, left = road.edge_offsets
    checked = 0
    truncated = False
    for k in range(0, 4500, 150):
        while base.t < k * base.dt - 1e-9:
            x = base.state
            # a crude lane keeper is enough: stay near the centre
            u = np.clip(
                0.5 * (base.preview.values[0, 0] / 10.0) * 2.7 - 0.05 * x[0] - 0.5 * x[2],
                -0.18,
                0.18,
            )
            _, _, terminated, truncated, _ = env.step(np.array([u]))
            assert not terminated
            if truncated:
                break
        frame = env.render()
        s = base.s
        for ds in (-8.0, 4.0, 10.0, 16.0):
            pixel = renderer.road_to_pixel(s + ds, 0.0)
            if 0 <= pixel[0] < 480 and 0 <= pixel[1] < 360:
                assert colour(frame, pixel) in ROAD_COLOURS | {rendering.TRAIL_FREE}, (k, ds)
                checked += 1
        for ds in (-10.0, 0.0, 10.0, 20.0):
            for lateral in (right - 2.5, left + 2.5):  # beyond the 0.6 m shoulder
                pixel = renderer.road_to_pixel(s + ds, lateral)
                if 2 <= pixel[0] < 478 and 2 <= pixel[1] < 358:
                    assert colour(frame, pixel) == rendering.GRASS, (k, ds, lateral)
                    checked += 1
        if truncated:
            break
    assert checked > 100
    assert road.profile.max_abs_curvature > 1 / 40.0  # the road is winding


def test_every_lane_is_drawn_with_markings() -> None:
    env = make_env(lanes=3, screen_width=640, screen_height=480, overlays=False, hud=False)
    base = env.unwrapped
    env.reset(seed=0)
    for _ in range(200):
        env.step(np.array([0.0]))
    frame = env.render()
    renderer = base.renderer
    road = base.road_geometry
    for lane in range(3):
        pixel = renderer.road_to_pixel(base.s + 12.0, road.lane_offset(lane) + 0.8)
        assert colour(frame, pixel) == rendering.ASPHALT
    # the left edge line is drawn (white), 3 lane widths from the right edge
    row_hits = 0
    for ds in np.linspace(-5.0, 20.0, 11):
        col, row = renderer.road_to_pixel(base.s + ds, road.edge_offsets[1])
        patch = frame[max(row - 2, 0) : row + 3, max(col - 2, 0) : col + 3]
        row_hits += bool(np.any(np.all(patch == rendering.MARKING, axis=-1)))
    assert row_hits >= 9


def test_hud_shows_filter_active(experiment, lqr_policy) -> None:
    env = penvs.SafetyFilterWrapper(
        make_env(road=experiment.road_geometry, screen_width=640, screen_height=360), "prev"
    )
    policy = lqr_policy(env)
    obs, info = env.reset(seed=0)
    badge = {}
    while True:
        obs, _, terminated, truncated, info = env.step(policy(obs))
        if terminated or truncated:
            break
        key = bool(info["intervened"])
        if key not in badge and (key or info["t"] > 1.0):
            frame = env.render()
            badge[key] = fraction(frame[:60, 320:], rendering.ALERT)
        if len(badge) == 2:
            break
    assert badge[True] > 0.02 and badge[False] == 0.0
    # the trail turns red where the filter intervenes (visible once it is longer than the car)
    for _ in range(50):
        obs, *_ = env.step(policy(obs))
    frame = env.render()
    assert fraction(frame, rendering.TRAIL_ACTIVE) > 0.0


def test_lqr_alone_outside_the_corridor_is_flagged(experiment, lqr_policy) -> None:
    env = make_env(road=experiment.road_geometry, screen_width=640, screen_height=360)
    policy = lqr_policy(env)
    obs, info = env.reset(seed=0)
    while abs(info["y"]) <= 0.65:
        obs, _, _, _, info = env.step(policy(obs))
    frame = env.render()
    assert fraction(frame[:60, 320:], rendering.TRAIL_OUTSIDE) > 0.02  # the badge
    assert fraction(frame, rendering.ALERT) == 0.0


def test_both_branches_of_a_hairpin_are_drawn() -> None:
    """On a road that comes back near itself, the part of the road far along ``s`` but close in
    the plane is drawn too (highway-env's stock lane drawing can drop one of them)."""
    import math

    from prevlane.roads import CurvatureProfile, Road

    radius, straight = 12.0, 60.0
    arc = math.pi * radius - 8.0
    s = [
        0.0,
        straight,
        straight + 8.0,
        straight + 8.0 + arc,
        straight + 16.0 + arc,
        2 * straight + 16.0 + arc,
    ]
    road = Road(CurvatureProfile(s, [0.0, 0.0, 1 / radius, 1 / radius, 0.0, 0.0]))
    env = make_env(
        road=road,
        v0=5.0,
        screen_width=480,
        screen_height=480,
        hud=False,
        overlays=False,
        camera_lead=0.0,
        scaling=8.0,
    )
    base = env.unwrapped
    env.reset(seed=0)
    for _ in range(400):  # 20 m along the outbound straight
        env.step(np.array([0.0]))
    frame = env.render()
    renderer = base.renderer
    s_back = road.length - base.s  # the point of the return branch opposite the ego
    gap = np.hypot(*np.subtract(road.position(s_back, 0.0), road.position(base.s, 0.0)))
    assert 20.0 < gap < 30.0 and s_back - base.s > 100.0
    for ds in (-5.0, 0.0, 5.0):
        pixel = renderer.road_to_pixel(s_back + ds, 0.0)
        assert 0 <= pixel[0] < 480 and 0 <= pixel[1] < 480
        assert colour(frame, pixel) == rendering.ASPHALT, ds
    between = renderer.road_to_pixel(base.s, radius)  # between the branches: grass
    assert colour(frame, between) == rendering.GRASS
