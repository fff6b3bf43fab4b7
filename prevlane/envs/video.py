"""Offscreen mp4 videos of :class:`~prevlane.envs.LaneKeepingEnv` episodes.

Frames are drawn by :class:`~prevlane.envs.rendering.SceneRenderer` and streamed to ffmpeg
through :func:`imageio_ffmpeg.write_frames` (H.264, ``yuv420p``, ``+faststart``: plays in
browsers), one frame at a time: nothing is kept in memory, unlike gymnasium's ``RecordVideo``
(which also needs moviepy). Several episodes can be shown side by side in one video
(:func:`record`): each panel is an environment with its own policy (and possibly a safety-filter
wrapper), all advanced to the same time before each frame.
"""

from __future__ import annotations

import math
import queue
import sys
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pygame

from prevlane.envs.rendering import raw_frame
from prevlane.errors import ConfigurationError, PrevlaneRuntimeError

__all__ = ["Panel", "VideoWriter", "check_mp4_path", "record"]

#: ffmpeg output options: libx264 at constant quality (crf 20) with the fastest preset (no
#: B-frames, no CABAC: constrained baseline, which every browser plays), a fast RGB -> YUV
#: conversion (the default bicubic swscale path alone limits 1280 x 720 to about 90 fps), and the
#: index at the start of the file (playback starts before the download ends).
X264_PARAMS = (
    "-preset",
    "ultrafast",
    "-crf",
    "20",
    "-sws_flags",
    "fast_bilinear",
    "-movflags",
    "+faststart",
)
DIVIDER = (20, 20, 20)
#: Frames waiting for the encoder at most.
QUEUE = 4


def check_mp4_path(path: str | Path, name: str = "path") -> Path:
    """``path`` as a :class:`~pathlib.Path` if it ends in ``.mp4`` (any case), else raise
    :class:`~prevlane.errors.ConfigurationError` naming ``name``: the stream is H.264 with an mp4
    index, which ffmpeg would otherwise put in whatever container the extension names."""
    out = Path(path)
    if out.suffix.lower() != ".mp4":
        raise ConfigurationError(
            f"{name} must be an .mp4 file (H.264 video), got {str(out)!r} (extension "
            f"{out.suffix or 'none'!r}); use a name ending in '.mp4'"
        )
    if out.is_dir():
        raise ConfigurationError(f"{name} must be a file, got the directory {str(out)!r}")
    return out


class VideoWriter:
    """Stream RGB frames (``width x height``) to an H.264 mp4 at ``fps``.

    ``path`` must end in ``.mp4`` (:func:`check_mp4_path`). Use as a context manager;
    :meth:`write` takes an (H, W, 3) uint8 RGB array, or raw bytes in
    the ffmpeg pixel format ``pix_fmt`` (for example ``"rgb24"``, or ``"bgr0"`` for the 32-bit
    pygame surfaces of :func:`~prevlane.envs.rendering.raw_frame`).
    """

    def __init__(
        self,
        path: str | Path,
        size: tuple[int, int],
        fps: float,
        pix_fmt: str = "rgb24",
        params: Sequence[str] = X264_PARAMS,
    ) -> None:
        import imageio_ffmpeg

        path = check_mp4_path(path)
        width, height = (int(v) for v in size)
        if width < 16 or height < 16 or width % 2 or height % 2:
            raise ConfigurationError(
                f"video size must be even and at least 16 x 16 px (H.264, yuv420p), got "
                f"{width}x{height}"
            )
        if not (math.isfinite(fps) and fps > 0):
            raise ConfigurationError(f"fps must be > 0, got {fps!r}")
        self.path = path
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # ffmpeg's exit status is not reported by imageio-ffmpeg: a file present after close()
        # is how a run that failed to open its output shows (close() checks).
        self.path.unlink(missing_ok=True)
        self.size = (width, height)
        self.fps = float(fps)
        self.pix_fmt = pix_fmt
        self.frames = 0
        self._error: BaseException | None = None
        self._gen = imageio_ffmpeg.write_frames(
            str(self.path),
            self.size,
            fps=self.fps,
            codec="libx264",
            pix_fmt_in=pix_fmt,
            pix_fmt_out="yuv420p",
            quality=None,
            macro_block_size=2,
            output_params=list(params),
        )
        self._gen.send(None)
        # A writer thread overlaps drawing the next frame with piping this one to ffmpeg (the
        # pipe write releases the GIL); the bounded queue keeps at most QUEUE frames in memory.
        self._queue: queue.Queue[bytes | None] = queue.Queue(maxsize=QUEUE)
        self._thread = threading.Thread(target=self._pump, name="prevlane-video", daemon=True)
        self._thread.start()

    def _pump(self) -> None:
        while True:
            data = self._queue.get()
            if data is None:
                return
            if self._error is not None:
                continue  # drain
            try:
                self._gen.send(data)
            except BaseException as exc:  # reported by write() / close()
                self._error = exc

    def write(self, frame: np.ndarray | bytes) -> None:
        if isinstance(frame, np.ndarray):
            if self.pix_fmt != "rgb24":
                raise ConfigurationError(
                    f"this writer takes raw {self.pix_fmt} bytes, not an RGB array"
                )
            w, h = self.size
            if frame.shape != (h, w, 3) or frame.dtype != np.uint8:
                raise ConfigurationError(
                    f"frame must be ({h}, {w}, 3) uint8, got {frame.shape} {frame.dtype}"
                )
            frame = np.ascontiguousarray(frame).tobytes()
        if self._gen is None:
            raise ConfigurationError(f"the video {self.path} is closed")
        if self._error is not None:
            raise PrevlaneRuntimeError(f"ffmpeg failed writing {self.path}: {self._error}")
        self._queue.put(bytes(frame))
        self.frames += 1

    def close(self) -> None:
        """Flush the queued frames and finish the file."""
        if self._gen is None:
            return
        self._queue.put(None)
        self._thread.join()
        gen, self._gen = self._gen, None
        gen.close()
        if self._error is not None:
            raise PrevlaneRuntimeError(f"ffmpeg failed writing {self.path}: {self._error}")
        if not (self.path.is_file() and self.path.stat().st_size > 0):
            raise PrevlaneRuntimeError(
                f"ffmpeg wrote no video to {self.path} (its messages are on stderr above)"
            )

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


@dataclass
class Panel:
    """One episode in a video: ``env`` (a LaneKeepingEnv, possibly wrapped) driven by
    ``policy(observation) -> action``. ``reset`` holds the keyword arguments of ``env.reset``."""

    env: Any
    policy: Callable[[np.ndarray], Any]
    reset: dict[str, Any] = field(default_factory=dict)
    observation: Any = None
    done: bool = False
    infos: list[dict[str, Any]] = field(default_factory=list)

    def start(self) -> None:
        self.observation, info = self.env.reset(**self.reset)
        self.done = False
        self.infos = [info]

    def advance_to(self, t: float) -> None:
        base = self.env.unwrapped
        while not self.done and base.t < t - 1e-9:
            action = self.policy(self.observation)
            self.observation, _, terminated, truncated, info = self.env.step(action)
            self.infos.append(info)
            self.done = bool(terminated or truncated)


def record(
    panels: Sequence[Panel],
    path: str | Path,
    *,
    duration: float,
    fps: float = 25.0,
    progress: bool = True,
    description: str = "render",
    poster: str | Path | None = None,
    poster_time: float | None = None,
) -> dict[str, Any]:
    """Write an mp4 of the panels side by side (left to right) over ``duration`` seconds.

    Frame ``j`` shows every panel at ``t = j / fps``; ``round(duration * fps)`` frames, so the
    video lasts ``duration`` (to a frame). Each frame stands for the interval up to the next one:
    after the last frame (``t = duration - 1 / fps``) every panel is run on to ``t = duration``,
    so the episodes (and ``infos``) cover the whole duration, ``duration / dt`` steps. Each
    panel's environment renders at its configured size; the heights must agree and the widths
    add up to the video's width. A progress bar (tqdm) goes to stderr if ``progress``.
    ``poster``: also save the frame at ``poster_time`` (s; None: the middle of the video) as a
    PNG there (a poster frame for an HTML ``<video>``). Returns ``{"path", "frames", "size",
    "fps", "infos", "poster"}`` (``infos``: each panel's step infos; ``poster``: its path or
    None).
    """
    path = check_mp4_path(path)
    poster_path = None if poster is None else Path(poster)
    if poster_path is not None and poster_path.suffix.lower() != ".png":
        raise ConfigurationError(f"poster must be a .png file, got {str(poster_path)!r}")
    if not panels:
        raise ConfigurationError("record needs at least one panel")
    renderers = [p.env.unwrapped.renderer for p in panels]
    heights = {r.height for r in renderers}
    if len(heights) != 1:
        raise ConfigurationError(f"panels must have the same height, got {sorted(heights)}")
    width = sum(r.width for r in renderers)
    height = heights.pop()
    n_frames = max(1, round(duration * fps))
    poster_frame = n_frames // 2 if poster_time is None else round(poster_time * fps)
    poster_frame = min(max(poster_frame, 0), n_frames - 1)
    canvas = pygame.Surface((width, height)) if len(panels) > 1 else None
    probe = canvas if canvas is not None else renderers[0].surface
    _, pix_fmt = raw_frame(probe)
    for panel in panels:
        panel.start()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_frames, unit="frame", desc=description, file=sys.stderr, leave=True)
    try:
        with VideoWriter(path, (width, height), fps, pix_fmt=pix_fmt) as writer:
            for j in range(n_frames):
                t = j / fps
                for panel in panels:
                    panel.advance_to(t)
                if canvas is None:
                    data, _ = renderers[0].render_raw(panels[0].env.unwrapped.scene())
                    frame = renderers[0].surface
                else:
                    x0 = 0
                    for panel, renderer in zip(panels, renderers, strict=True):
                        canvas.blit(renderer.draw(panel.env.unwrapped.scene()), (x0, 0))
                        if x0:
                            pygame.draw.line(canvas, DIVIDER, (x0, 0), (x0, height), 3)
                        x0 += renderer.width
                    data, _ = raw_frame(canvas)
                    frame = canvas
                if poster_path is not None and j == poster_frame:
                    poster_path.parent.mkdir(parents=True, exist_ok=True)
                    pygame.image.save(frame, str(poster_path))
                writer.write(data)
                if bar is not None:
                    bar.update(1)
            for panel in panels:
                panel.advance_to(duration)
    finally:
        if bar is not None:
            bar.close()
    return {
        "path": str(path),
        "frames": n_frames,
        "size": (width, height),
        "fps": fps,
        "infos": [p.infos for p in panels],
        "poster": None if poster_path is None else str(poster_path),
    }
