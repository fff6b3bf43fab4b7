"""The HUD and legend of the renderer: the departure warning, the LQR panel, scales, legend."""

from __future__ import annotations

import dataclasses
import math

import gymnasium as gym
import numpy as np
import pytest

import prevlane.envs as penvs
from prevlane.envs import rendering


def _fraction(frame: np.ndarray, rgb) -> float:
    return float(np.mean(np.all(frame == np.array(rgb, dtype=np.uint8), axis=-1)))


def _env(filtered: bool):
    env = gym.make(
        penvs.ENV_ID,
        render_mode="rgb_array",
        config={"screen_width": 640, "screen_height": 360, "label": "test"},
    )
    return penvs.SafetyFilterWrapper(env, "prev") if filtered else env


def _scene_after(env, steps: int = 30):
    env.reset(seed=0)
    for _ in range(steps):
        env.step(np.array([0.0]))
    return env.unwrapped.scene()


def test_departure_warning_is_drawn_when_the_scene_has_one() -> None:
    env = _env(True)
    try:
        scene = _scene_after(env)
        renderer = env.unwrapped.renderer
        quiet = dataclasses.replace(scene, departure_warning_time=None)
        warned = dataclasses.replace(scene, departure_warning_time=1.234)
        texts = [t for t, _ in renderer.hud_lines(warned)]
        assert texts[-1] == "DEPARTURE WARNING: leaves the band in 1.23 s"
        assert all("WARNING" not in t for t, _ in renderer.hud_lines(quiet))
        hud = (slice(0, 180), slice(0, 320))
        assert _fraction(renderer.render(quiet)[hud], rendering.WARNING) == 0.0
        assert _fraction(renderer.render(warned)[hud], rendering.WARNING) > 1e-4
    finally:
        env.close()


def test_departure_warning_of_a_scene_or_its_info() -> None:
    class Scene:
        filter_info = {"departure_warning_time": 0.5}

    assert rendering.departure_warning(Scene()) == 0.5
    Scene.departure_warning_time = 2
    assert rendering.departure_warning(Scene()) == 2.0
    Scene.departure_warning_time = math.inf
    assert rendering.departure_warning(Scene()) is None
    Scene.departure_warning_time = None
    Scene.filter_info = {}
    assert rendering.departure_warning(Scene()) is None


@pytest.mark.parametrize("filtered", [False, True])
def test_hud_says_what_the_panel_has(filtered: bool) -> None:
    env = _env(filtered)
    try:
        texts = [t for t, _ in env.unwrapped.renderer.hud_lines(_scene_after(env))]
        if filtered:
            assert any(t.startswith("u - k = ") and t.endswith(" rad") for t in texts)
            assert not any("- rad" in t for t in texts)
        else:
            assert "no safety filter: u = legacy input k" in texts
            assert not any(t.startswith("u - k") or t.startswith("h = ") for t in texts)
    finally:
        env.close()


def test_corridor_band_and_legend_are_drawn() -> None:
    env = _env(True)
    try:
        scene = _scene_after(env)
        frame = env.unwrapped.renderer.render(scene)
        assert _fraction(frame, rendering.CORRIDOR_BAND) > 0.005
        legend = frame[-110:, :260]
        for colour in (
            rendering.CORRIDOR,
            rendering.PREVIEW,
            rendering.TRAIL_FREE,
            rendering.TRAIL_ACTIVE,
            rendering.TRAIL_OUTSIDE,
        ):
            assert _fraction(legend, colour) > 1e-3, colour
    finally:
        env.close()


@pytest.mark.parametrize("scaling", [8.0, 16.0, 40.0])
def test_the_legend_states_the_scale_and_draws_a_metre(scaling: float) -> None:
    """The last legend row draws a 1 m bar (``scaling`` px long) and says how many centimetres
    one pixel is, so a viewer knows that panels differing by less do not show it."""
    env = gym.make(
        penvs.ENV_ID,
        render_mode="rgb_array",
        config={"screen_width": 640, "screen_height": 360, "scaling": scaling},
    )
    try:
        scene = _scene_after(env, 5)
        renderer = env.unwrapped.renderer
        color, text = renderer.legend_items(scene)[-1]
        assert color is None
        assert text.startswith(f"1 m; 1 px = {100.0 / scaling:.0f} cm")
        frame = renderer.render(scene)
        pad, line_h = 4, renderer._font.get_linesize()  # the legend's layout at 360 px high
        top = 360 - (6 * line_h + 2 * pad) - pad + pad + 5 * line_h
        bar = max(max(8, line_h - 4), round(scaling))
        row = frame[top + line_h // 2, 2 * pad : 2 * pad + bar + 1]
        assert np.all(row == np.array(rendering.TEXT, dtype=np.uint8))  # the 1 m bar, drawn
        assert not np.all(frame[top + line_h // 2, 2 * pad + bar + 2] == rendering.TEXT)
    finally:
        env.close()
