"""``render_mode="human"``: a pygame window where a display exists, a one-line error where none
does (instead of frames drawn to an invisible offscreen surface)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import pytest

import prevlane.envs as penvs
from prevlane.errors import ConfigurationError

REPO = Path(__file__).resolve().parents[2]
X11_PLATFORM = sys.platform not in ("win32", "darwin")


@pytest.mark.parametrize(
    "environ",
    [
        pytest.param(
            {},
            marks=pytest.mark.skipif(not X11_PLATFORM, reason="DISPLAY is an X11/Wayland thing"),
            id="no-display",
        ),
        pytest.param({"DISPLAY": ":0", "SDL_VIDEODRIVER": "dummy"}, id="dummy-driver"),
        pytest.param(
            {"WAYLAND_DISPLAY": "wayland-0", "SDL_VIDEODRIVER": "offscreen"}, id="offscreen-driver"
        ),
    ],
)
def test_human_mode_without_a_display_is_an_error(monkeypatch, environ) -> None:
    for name in ("DISPLAY", "WAYLAND_DISPLAY", "SDL_VIDEODRIVER"):
        monkeypatch.delenv(name, raising=False)
    for name, value in environ.items():
        monkeypatch.setenv(name, value)
    for make in (
        lambda: gym.make(penvs.ENV_ID, render_mode="human"),
        lambda: penvs.LaneKeepingEnv(render_mode="human"),
    ):
        with pytest.raises(ConfigurationError) as exc:
            make()
        message = str(exc.value)
        assert "\n" not in message
        assert "render_mode='human'" in message and "'rgb_array'" in message
        if "SDL_VIDEODRIVER" in environ:
            assert f"SDL_VIDEODRIVER={environ['SDL_VIDEODRIVER']}" in message
        else:
            assert "DISPLAY" in message


#: Run under Xvfb: an episode in human mode, then what the window shows.
WINDOW_SCRIPT = """
import json, time
import numpy as np, pygame, gymnasium as gym
import prevlane.envs as penvs

env = gym.make(penvs.ENV_ID, render_mode="human", screen_width=320, screen_height=240)
base = env.unwrapped
env.reset(seed=0)
screen = pygame.display.get_surface()
start = time.perf_counter()
for _ in range(20):
    env.step(np.array([0.01]))
elapsed = time.perf_counter() - start
shown = pygame.surfarray.array3d(screen)
drawn = pygame.surfarray.array3d(base.renderer.surface)
print(json.dumps({
    "driver": pygame.display.get_driver(), "size": list(screen.get_size()),
    "render": repr(env.render()), "same": bool(np.array_equal(shown, drawn)),
    "std": float(shown.std()), "elapsed": elapsed, "fps": base.metadata["render_fps"],
}))
env.close()
closed = not pygame.display.get_init()
# gymnasium's checker, whose render part makes the env in every declared mode, human included
from gymnasium.utils.env_checker import check_env
check_env(gym.make(penvs.ENV_ID, render_mode="rgb_array", screen_width=320,
                   screen_height=240).unwrapped)
print(json.dumps({"display_closed": closed, "check_env": "ok"}))
"""


def test_human_mode_opens_a_window_under_xvfb() -> None:
    xvfb_run = shutil.which("xvfb-run")
    if xvfb_run is None:
        pytest.skip(
            "Xvfb is not installed, so render_mode='human' is not tested: install it "
            "(Debian/Ubuntu: apt-get install xvfb; Fedora: dnf install xorg-x11-server-Xvfb)"
        )
    environ = {k: v for k, v in os.environ.items() if k not in ("SDL_VIDEODRIVER", "DISPLAY")}
    environ["PYTHONPATH"] = os.pathsep.join([str(REPO), environ.get("PYTHONPATH", "")])
    proc = subprocess.run(
        [
            xvfb_run,
            "--auto-servernum",
            "--server-args=-screen 0 640x480x24",
            sys.executable,
            "-c",
            WINDOW_SCRIPT,
        ],
        capture_output=True,
        text=True,
        env=environ,
        cwd=REPO,
        timeout=180,
    )
    assert proc.returncode == 0, proc.stderr
    lines = [json.loads(line) for line in proc.stdout.strip().splitlines()[-2:]]
    window, after = lines
    assert window["driver"] == "x11" and window["size"] == [320, 240]
    assert window["render"] == "None"  # human mode draws in step/reset, returns nothing
    assert window["same"] and window["std"] > 20.0  # the window shows the scene
    # paced to render_fps (1 / dt = 100 frames per s): 20 steps take at least ~19 frame periods
    assert window["fps"] == 100 and window["elapsed"] >= 0.15
    assert after == {"display_closed": True, "check_env": "ok"}
