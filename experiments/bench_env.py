"""Benchmark of the highway-env environment: ``prevlane bench env``.

Measured on the default scenario of ``prevlane/LaneKeeping-v0`` (the lane-keeping experiment's
S-curve, ``v0 = 20 m/s``, ``dt = 10 ms``, 3 s preview, ``u_max = 0.18 rad``) driven by the
experiment's LQR:

(a) ``env.step`` without rendering (the unwrapped environment: exact lateral step, preview,
    pose of the ego in the highway-env scene, observation, info); median and p99 per call;
(b) the same through the Prev-CBF wrapper (``SafetyFilterWrapper(env, "prev")``), and a
    three-lane scene with eight IDM vehicles (traffic stepped by highway-env), for reference;
(c) rendering and encoding a 1280 x 720 H.264 video as ``prevlane render`` does (four control
    steps per frame at 25 fps, draw, copy the pixels, stream to ffmpeg): frames per second over
    the whole loop, and the draw time per frame (median, p99).

Timings use ``time.perf_counter_ns`` with the garbage collector paused; BLAS is limited to one
thread. ffmpeg runs in its own process, so (c) depends on the number of free cores.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from prevlane.experiments.bench_common import (
    TargetCheck,
    add_benchmark_parser,
    check_counts,
    gc_paused,
    report,
    single_threaded_blas,
    software,
)

#: Targets printed with PASS/FAIL.
TARGET_STEP_MEDIAN_MS = 0.3
TARGET_RENDER_FPS = 40.0
WIDTH, HEIGHT, FPS = 1280, 720, 25.0


def _stats_ms(ns: list[int]) -> tuple[float, float]:
    ms = np.asarray(ns, dtype=float) / 1e6
    return float(np.median(ms)), float(np.percentile(ms, 99))


def _make(config: dict[str, Any] | None = None, render: bool = False, wrapper: str | None = None):
    import gymnasium as gym

    import prevlane.envs as penvs

    env = gym.make(penvs.ENV_ID, render_mode="rgb_array" if render else None, config=config)
    if wrapper is not None:
        env = penvs.SafetyFilterWrapper(env, wrapper)
    return env


def _lqr(env):
    from prevlane.controllers.lqr import LaneKeepingLQR

    base = env.unwrapped
    legacy = LaneKeepingLQR.from_params(base.params)
    return lambda obs: legacy(0.0, *base.decode(obs))


def _time_steps(env, steps: int, warmup: int, step_fn=None) -> list[int]:
    """Time ``steps`` calls of ``step_fn(action)`` (default ``env.unwrapped.step``), resetting
    when an episode ends (resets are not timed)."""
    policy = _lqr(env)
    step = step_fn or env.unwrapped.step
    obs, _ = env.reset(seed=0)
    ns: list[int] = []
    clock = time.perf_counter_ns
    with gc_paused():
        for i in range(steps + warmup):
            action = policy(obs)
            t0 = clock()
            obs, _, terminated, truncated, _ = step(action)
            t1 = clock()
            if i >= warmup:
                ns.append(t1 - t0)
            if terminated or truncated:
                obs, _ = env.reset(seed=0)
    return ns


def _time_video(frames: int) -> dict[str, Any]:
    from prevlane.envs.rendering import raw_frame
    from prevlane.envs.video import VideoWriter

    env = _make(
        {"screen_width": WIDTH, "screen_height": HEIGHT, "label": "LQR + Prev-CBF"},
        render=True,
        wrapper="prev",
    )
    base = env.unwrapped
    policy = _lqr(env)
    renderer = base.renderer
    steps_per_frame = round(1.0 / (FPS * base.dt))
    draw_ns: list[int] = []
    clock = time.perf_counter_ns
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.mp4"
        obs, _ = env.reset(seed=0)
        _, pix_fmt = raw_frame(renderer.surface)
        start = time.perf_counter()
        with VideoWriter(path, (WIDTH, HEIGHT), FPS, pix_fmt=pix_fmt) as writer:
            for _ in range(frames):
                for _ in range(steps_per_frame):
                    obs, _, terminated, truncated, _ = env.step(policy(obs))
                    if terminated or truncated:
                        obs, _ = env.reset(seed=0)
                t0 = clock()
                data, _ = renderer.render_raw(base.scene())
                draw_ns.append(clock() - t0)
                writer.write(data)
        elapsed = time.perf_counter() - start
        size = path.stat().st_size
    env.close()
    draw_median, draw_p99 = _stats_ms(draw_ns)
    return {
        "render_fps": frames / elapsed,
        "draw_ms_median": draw_median,
        "draw_ms_p99": draw_p99,
        "video_bytes_per_frame": size / frames,
        "frames": frames,
        "steps_per_frame": steps_per_frame,
    }


def run_env_benchmark(steps: int = 5000, frames: int = 200, warmup: int = 200) -> dict[str, Any]:
    """(a)-(c) of the module docstring; returns a JSON-ready dict."""
    check_counts(steps=steps, frames=frames)
    with single_threaded_blas():
        env = _make()
        step_median, step_p99 = _stats_ms(_time_steps(env, steps, warmup))
        wrapped = _make(wrapper="prev")
        wrapped_median, wrapped_p99 = _stats_ms(
            _time_steps(wrapped, steps, warmup, step_fn=wrapped.step)
        )
        traffic = _make({"lanes": 3, "traffic": 8})
        traffic_steps = max(100, steps // 10)
        traffic_median, traffic_p99 = _stats_ms(
            _time_steps(traffic, traffic_steps, min(warmup, traffic_steps))
        )
        video = _time_video(frames)
    import gymnasium
    import highway_env
    import imageio_ffmpeg
    import pygame

    from prevlane.prediction import KERNEL_DESCRIPTION

    base = env.unwrapped
    return {
        "step_ms_median": step_median,
        "step_ms_p99": step_p99,
        "wrapped_prev_step_ms_median": wrapped_median,
        "wrapped_prev_step_ms_p99": wrapped_p99,
        "traffic_step_ms_median": traffic_median,
        "traffic_step_ms_p99": traffic_p99,
        **video,
        "targets": {
            "step_ms_median_le": TARGET_STEP_MEDIAN_MS,
            "render_fps_ge": TARGET_RENDER_FPS,
        },
        "steps": steps,
        "traffic_steps": traffic_steps,
        "size": [WIDTH, HEIGHT],
        "fps": FPS,
        "dt": base.dt,
        "preview_samples": base.grid.n_samples,
        **software(
            gymnasium=gymnasium.__version__,
            highway_env=getattr(highway_env, "__version__", "unknown"),
            pygame=pygame.version.ver,
            kernel=KERNEL_DESCRIPTION,
            ffmpeg=imageio_ffmpeg.get_ffmpeg_version(),
        ),
    }


def target_checks(result: dict[str, Any]) -> list[TargetCheck]:
    """(description, passed, measured) for each target."""
    return [
        (
            f"env.step median <= {TARGET_STEP_MEDIAN_MS:g} ms",
            result["step_ms_median"] <= TARGET_STEP_MEDIAN_MS,
            f"{result['step_ms_median']:.3f} ms (p99 {result['step_ms_p99']:.3f} ms)",
        ),
        (
            f"{WIDTH}x{HEIGHT} render + encode >= {TARGET_RENDER_FPS:g} fps",
            result["render_fps"] >= TARGET_RENDER_FPS,
            f"{result['render_fps']:.1f} fps",
        ),
    ]


def format_report(result: dict[str, Any]) -> str:
    lines = [
        f"prevlane env benchmark: prevlane/LaneKeeping-v0 defaults (dt = {result['dt'] * 1e3:g} "
        f"ms, preview {result['preview_samples']} samples), {result['steps']} timed steps; "
        f"video {result['size'][0]}x{result['size'][1]} at {result['fps']:g} fps, "
        f"{result['frames']} frames",
        f"python {result['python']}, gymnasium {result['gymnasium']}, highway-env "
        f"{result['highway_env']}, pygame {result['pygame']}, ffmpeg {result['ffmpeg']}, "
        f"kernel: {result['kernel']}",
        "",
        f"{'name':<44}{'median':>10}{'p99':>10}{'target':>12}",
    ]
    rows = [
        ("env.step, no rendering (ms)", "step_ms", f"<= {TARGET_STEP_MEDIAN_MS:g}"),
        ("env.step via Prev-CBF wrapper (ms)", "wrapped_prev_step_ms", ""),
        ("env.step, 3 lanes + 8 IDM vehicles (ms)", "traffic_step_ms", ""),
        ("draw one 1280x720 frame (ms)", "draw_ms", ""),
    ]
    for label, key, target in rows:
        lines.append(
            f"{label:<44}{result[key + '_median']:>10.3f}{result[key + '_p99']:>10.3f}{target:>12}"
        )
    lines.append(
        f"{'render + encode, whole loop (fps)':<44}{result['render_fps']:>10.1f}{'':>10}"
        f"{'>= ' + format(TARGET_RENDER_FPS, 'g'):>12}"
    )
    lines.append(f"video size: {result['video_bytes_per_frame'] / 1e3:.1f} kB per frame")
    return report(lines, target_checks(result))


#: ``prevlane bench env`` lives in the ``bench`` group of :mod:`experiments.cli`.
COMMAND_GROUP = "bench"


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``env`` under ``prevlane bench``."""
    return add_benchmark_parser(
        subparsers,
        "env",
        doc=__doc__,
        help="time env.step and 1280x720 render + encode of prevlane/LaneKeeping-v0",
        options=(("--steps", int, 5000, "timed steps"), ("--frames", int, 200, "video frames")),
        benchmark=lambda steps, frames: run_env_benchmark(
            steps=steps, frames=frames, warmup=min(200, steps)
        ),
        format_report=format_report,
        target_checks=target_checks,
    )


def main(argv: list[str] | None = None) -> int:
    """``python -m experiments.bench_env`` (the same as ``prevlane bench env``)."""
    from prevlane.experiments.cli import main as cli_main

    return cli_main(["bench", "env", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    raise SystemExit(main())
