"""Offscreen drawing of the lane-keeping scene on a highway-env ``WorldSurface``.

The road surface and its markings are drawn here, not with highway-env's ``LaneGraphics``:
highway-env picks the part of a lane to draw from the projection of the window's corner, which
drops the lane under the ego on roads that come back near themselves, and its
``CONTINUOUS_LINE`` is one straight chord across the window. Here the whole road (with straight
continuations past both ends) is sampled once every :data:`SAMPLE_STEP` m into polylines, cut
into chunks with bounding boxes, and every frame draws the chunks that intersect the window.
So every visible part of the road is drawn, curves are polylines (chord error below 1 cm for
radii above 13 m), and the cost does not depend on the road's length.

Overlays (``overlays=True``): the corridor ``|y| <= y_max`` around the ego's lane centre (a
tinted band between solid amber edges), the preview window (a blue strip on the centre
line over ``[s, s + v0 T_p]``, a tick every second and a bar at its end, which lies beyond the
window when ``v0 T_p`` exceeds the view), the ego's trail (green, red where the safety filter
changed the input, magenta where the ego is outside the corridor), and a colour legend. HUD
(``hud=True``): label, time, ``y``, steering, ``u - k``, ``h`` and stopping time (or "no safety
filter"), the early departure warning when the scene carries one (``departure_warning_time``,
s ahead), a lateral-offset gauge with its scale, a chart of ``y`` over the trail's time window
with its scale, and a badge: "FILTER ACTIVE" when the filter changes the input, "OUTSIDE
CORRIDOR", "OFF ROAD". Vehicles are drawn with highway-env's ``VehicleGraphics``.

No display is opened (plain ``pygame.Surface``; only ``pygame.font`` is initialised), so the
frames are the same whatever ``SDL_VIDEODRIVER`` is, including ``dummy`` (with which highway-env's
own viewer gives black frames). :class:`SceneWindow` shows these frames in a pygame window
(``render_mode="human"``); :func:`no_display_reason` tells beforehand why none could open.
"""

from __future__ import annotations

import math
import os
import sys
from typing import TYPE_CHECKING, Any

import numpy as np
import pygame
from highway_env.road.graphics import WorldSurface
from highway_env.vehicle.graphics import VehicleGraphics

from prevlane.errors import ConfigurationError
from prevlane.roads import Road

if TYPE_CHECKING:
    from prevlane.envs.lane_keeping import SceneState

__all__ = [
    "SAMPLE_STEP",
    "VIEW_SPAN",
    "SceneRenderer",
    "SceneWindow",
    "departure_warning",
    "no_display_reason",
    "raw_frame",
]

#: Spacing (m) of the road polylines.
SAMPLE_STEP = 1.0
#: Default span (m) of the shorter side of the window.
VIEW_SPAN = 40.0
#: Samples per chunk (culling unit).
CHUNK = 24
#: Dashes of lane separators: length and period (m).
DASH_LENGTH, DASH_PERIOD = 3.0, 9.0

GRASS = (86, 124, 66)
ASPHALT = (92, 94, 98)
SHOULDER = (120, 120, 116)
MARKING = (238, 238, 232)
CORRIDOR = (255, 176, 40)
#: Fill of the corridor band: the asphalt tinted towards :data:`CORRIDOR` (opaque, so that a
#: pixel of the band has this exact colour).
CORRIDOR_BAND = (128, 112, 84)
#: Half-width (m) of the preview strip on the centre line.
PREVIEW_HALF_WIDTH = 0.12
WARNING = (255, 190, 40)
SCALE_TEXT = (170, 176, 184)
PREVIEW = (62, 108, 170)
PREVIEW_TICK = (150, 200, 255)
TRAIL_FREE = (90, 230, 130)
TRAIL_ACTIVE = (245, 70, 60)
TRAIL_OUTSIDE = (235, 90, 215)
#: Trail colours by code (:data:`prevlane.envs.lane_keeping.TRAIL_FREE` etc.): free, filter
#: active, outside the corridor.
TRAIL_COLORS = (TRAIL_FREE, TRAIL_ACTIVE, TRAIL_OUTSIDE)
HUD_BG = (18, 20, 24, 180)
TEXT = (235, 238, 240)
ALERT = (250, 60, 50)


def departure_warning(scene: Any) -> float | None:
    """The early departure warning of a scene: ``departure_warning_time`` (s ahead: when the
    car will leave the band whatever the input) of the scene, or of its filter info; None when
    there is none (or it is not finite)."""
    value = getattr(scene, "departure_warning_time", None)
    if value is None:
        value = (getattr(scene, "filter_info", None) or {}).get("departure_warning_time")
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _fmt(value: Any, spec: str, unit: str = "") -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{value:{spec}}{unit}"


class SceneRenderer:
    """Draws :class:`~prevlane.envs.lane_keeping.SceneState` frames of ``width x height`` px.

    ``scaling``: px per m (None: the shorter side spans :data:`VIEW_SPAN` m); ``camera_lead``
    (m): the window is centred on the road this far ahead of the ego (None: 30 % of the shorter
    side's span).
    """

    def __init__(
        self,
        road: Road,
        width: int = 1280,
        height: int = 720,
        *,
        scaling: float | None = None,
        camera_lead: float | None = None,
        overlays: bool = True,
        hud: bool = True,
        label: str | None = None,
    ) -> None:
        if not pygame.font.get_init():
            pygame.font.init()
        self.width, self.height = int(width), int(height)
        short = min(self.width, self.height)
        self.scaling = float(scaling) if scaling else short / VIEW_SPAN
        self.camera_lead = 0.3 * short / self.scaling if camera_lead is None else camera_lead
        self.overlays = overlays
        self.hud = hud
        self.label = label
        self.surface = WorldSurface(
            (self.width, self.height), 0, pygame.Surface((self.width, self.height))
        )
        self.surface.scaling = self.scaling
        size = max(12, round(self.height / 32))
        self._font = pygame.font.Font(None, size)
        self._font_big = pygame.font.Font(None, round(size * 1.6))
        self._font_title = pygame.font.Font(None, round(size * 1.25))
        self._font_small = pygame.font.Font(None, max(10, round(size * 0.8)))
        self._road: Road | None = None
        self._origin = np.zeros(2)
        self.set_road(road)

    # -- geometry, once per road -----------------------------------------------------------------

    def set_road(self, road: Road) -> None:
        """Sample ``road`` into chunked polylines (no-op if it is the current road)."""
        if road is self._road:
            return
        self._road = road
        view = math.hypot(self.width, self.height) / self.scaling
        ext = view + abs(self.camera_lead) + 50.0
        n = max(2, math.ceil((road.length + 2.0 * ext) / SAMPLE_STEP) + 1)
        s = -ext + SAMPLE_STEP * np.arange(n)
        self._s = s
        right, left = road.edge_offsets
        self._edges = (self._world(s, right), self._world(s, left))
        self._corridor_offsets = None
        self._corridor: tuple[np.ndarray, np.ndarray] | None = None
        self._shoulder = 0.6  # m of lighter shoulder outside each edge
        self._outer = (
            self._world(s, right - self._shoulder),
            self._world(s, left + self._shoulder),
        )
        starts = [(i, i + CHUNK) for i in range(0, n - 1, CHUNK)]
        self._chunks = [(i0, min(i1, n - 1)) for i0, i1 in starts]
        boxes = []
        for i0, i1 in self._chunks:
            pts = np.concatenate((self._outer[0][i0 : i1 + 1], self._outer[1][i0 : i1 + 1]))
            boxes.append((*pts.min(axis=0), *pts.max(axis=0)))
        self._boxes = np.array(boxes)
        # lane separators: dashes, assigned to chunks by their start
        dash_s = np.arange(-ext, road.length + ext, DASH_PERIOD)
        self._dashes: list[list[np.ndarray]] = [[] for _ in self._chunks]
        for lane in range(1, road.n_lanes):
            offset = road.lane_offset(lane) - 0.5 * road.lane_width
            a = self._world(dash_s, offset)
            b = self._world(dash_s + DASH_LENGTH, offset)
            chunk = np.clip(((dash_s + ext) / SAMPLE_STEP) // CHUNK, 0, len(self._chunks) - 1)
            for c, p, q in zip(chunk.astype(int), a, b, strict=True):
                self._dashes[c].append(np.array([p, q]))
        self._dash_arrays = [np.array(d) if d else None for d in self._dashes]

    def _world(self, s: np.ndarray, lateral: float) -> np.ndarray:
        x, y = self._road.position(s, lateral)
        return np.column_stack((x, -np.asarray(y)))

    def _corridor_lines(self, y_max: float) -> tuple[np.ndarray, np.ndarray]:
        if self._corridor is None or self._corridor_offsets != y_max:
            self._corridor_offsets = y_max
            self._corridor = (self._world(self._s, -y_max), self._world(self._s, y_max))
        return self._corridor

    # -- drawing ---------------------------------------------------------------------------------

    def world_to_pixel(self, X: float, Y: float) -> tuple[int, int]:
        """Pixel ``(column, row)`` of highway-env world point ``(X, Y)`` in the last frame."""
        col, row = (np.array([X, Y]) - self._origin) * self.scaling
        return int(col), int(row)

    def road_to_pixel(self, s: float, lateral: float) -> tuple[int, int]:
        """Pixel ``(column, row)`` of the road point at arc length ``s``, offset ``lateral``."""
        x, y = self._road.position(float(s), float(lateral))
        return self.world_to_pixel(x, -y)

    def _px(self, points: np.ndarray) -> list:
        return ((points - self._origin) * self.scaling).astype(np.int64).tolist()

    def _visible_chunks(self) -> np.ndarray:
        lo = self._origin
        hi = lo + np.array([self.width, self.height]) / self.scaling
        b = self._boxes
        mask = (b[:, 2] >= lo[0]) & (b[:, 0] <= hi[0]) & (b[:, 3] >= lo[1]) & (b[:, 1] <= hi[1])
        return np.flatnonzero(mask)

    def draw(self, scene: SceneState) -> pygame.Surface:
        """Draw ``scene`` on the surface and return it."""
        self.set_road(scene.road)
        surf = self.surface
        road = scene.road
        cx, cy = road.position(scene.s + self.camera_lead, 0.0)
        centre = np.array([cx, -cy])
        self._origin = centre - 0.5 * np.array([self.width, self.height]) / self.scaling
        surf.origin = self._origin
        surf.fill(GRASS)
        visible = self._visible_chunks()
        line_w = max(1, round(0.15 * self.scaling))
        for c in visible:
            i0, i1 = self._chunks[c]
            outer_r, outer_l = self._outer[0][i0 : i1 + 1], self._outer[1][i0 : i1 + 1]
            pygame.draw.polygon(surf, SHOULDER, self._px(np.concatenate((outer_r, outer_l[::-1]))))
        for c in visible:
            i0, i1 = self._chunks[c]
            right, left = self._edges[0][i0 : i1 + 1], self._edges[1][i0 : i1 + 1]
            pygame.draw.polygon(surf, ASPHALT, self._px(np.concatenate((right, left[::-1]))))
        if self.overlays:
            self._draw_corridor_fill(scene, visible)
            self._draw_preview(scene)
        for c in visible:
            i0, i1 = self._chunks[c]
            for edge in self._edges:
                pygame.draw.lines(surf, MARKING, False, self._px(edge[i0 : i1 + 1]), line_w)
            dashes = self._dash_arrays[c]
            if dashes is not None:
                pts = self._px(dashes.reshape(-1, 2))
                for j in range(0, len(pts), 2):
                    pygame.draw.line(surf, MARKING, pts[j], pts[j + 1], line_w)
        if self.overlays:
            lines = self._corridor_lines(scene.y_max)
            corridor_w = max(2, round(0.08 * self.scaling))
            for c in visible:
                i0, i1 = self._chunks[c]
                for line in lines:
                    pygame.draw.lines(
                        surf, CORRIDOR, False, self._px(line[i0 : i1 + 1]), corridor_w
                    )
            self._draw_trail(scene)
        for vehicle in scene.vehicles:
            VehicleGraphics.display(vehicle, surf, offscreen=True)
        if self.hud:
            self._draw_hud(scene)
            if self.overlays:
                self._draw_legend(scene)
        return surf

    def _draw_corridor_fill(self, scene: SceneState, visible: np.ndarray) -> None:
        """The corridor ``|y| <= y_max`` as a tinted band (drawn under the markings)."""
        lo, hi = self._corridor_lines(scene.y_max)
        for c in visible:
            i0, i1 = self._chunks[c]
            band = np.concatenate((lo[i0 : i1 + 1], hi[i0 : i1 + 1][::-1]))
            pygame.draw.polygon(self.surface, CORRIDOR_BAND, self._px(band))

    def legend_items(self, scene: SceneState) -> list[tuple[tuple[int, int, int] | None, str]]:
        """The legend's rows, ``(colour, text)``: corridor, preview, trail, then the scale
        (colour None: drawn as a 1 m bar) with the smallest lateral difference one pixel shows,
        so that a viewer knows when two panels differ by less than the picture can tell (the
        HUD's ``y`` and its sparkline read it to the millimetre)."""
        horizon = float(scene.preview_times[-1])
        cm_per_px = 100.0 / self.scaling
        return [
            (CORRIDOR, f"corridor |y| <= {scene.y_max:g} m"),
            (PREVIEW, f"preview {horizon:g} s = {scene.v0 * horizon:.0f} m ahead, tick 1 s"),
            (TRAIL_FREE, "trail: legacy input"),
            (TRAIL_ACTIVE, "trail: filter changed the input"),
            (TRAIL_OUTSIDE, "trail: outside the corridor"),
            (None, f"1 m; 1 px = {cm_per_px:.0f} cm: smaller gaps, see y above"),
        ]

    def _draw_legend(self, scene: SceneState) -> None:
        """Colour legend at the bottom left (:meth:`legend_items`)."""
        items = self.legend_items(scene)
        pad = max(4, self.height // 120)
        line_h = self._font.get_linesize()
        swatch = max(8, line_h - 4)
        bar = max(swatch, round(self.scaling))  # 1 m on screen
        w = max(self._font.size(text)[0] for _, text in items) + max(swatch, bar) + 3 * pad
        h = len(items) * line_h + 2 * pad
        x0, y0 = pad, self.height - h - pad
        box = pygame.Surface((w, h), pygame.SRCALPHA)
        box.fill(HUD_BG)
        self.surface.blit(box, (x0, y0))
        for i, (color, text) in enumerate(items):
            top = y0 + pad + i * line_h
            if color is None:
                mid = top + line_h // 2
                pygame.draw.line(self.surface, TEXT, (x0 + pad, mid), (x0 + pad + bar, mid), 2)
                for end in (x0 + pad, x0 + pad + bar):
                    pygame.draw.line(self.surface, TEXT, (end, mid - 3), (end, mid + 3), 1)
                self._text(text, (x0 + 2 * pad + bar, top))
            else:
                pygame.draw.rect(self.surface, color, (x0 + pad, top + 2, swatch, swatch - 2))
                self._text(text, (x0 + 2 * pad + max(swatch, bar), top))

    def _draw_preview(self, scene: SceneState) -> None:
        """The previewed road ahead: a strip on the centre line from ``s`` to ``s + v0 T_p``,
        a tick across the corridor every second and a wider bar at its end."""
        horizon = float(scene.preview_times[-1])
        length = scene.v0 * horizon
        n = max(2, math.ceil(length / SAMPLE_STEP) + 1)
        s = scene.s + np.linspace(0.0, length, n)
        half = PREVIEW_HALF_WIDTH
        a, b = self._world(s, -half), self._world(s, half)
        pygame.draw.polygon(self.surface, PREVIEW, self._px(np.concatenate((a, b[::-1]))))
        tick_w = max(1, round(0.1 * self.scaling))
        seconds = np.arange(1, math.floor(horizon + 1e-9) + 1, dtype=float)
        if seconds.size:
            st = scene.s + scene.v0 * seconds
            p = self._px(self._world(st, -scene.y_max))
            q = self._px(self._world(st, scene.y_max))
            for a_px, b_px in zip(p, q, strict=True):
                pygame.draw.line(self.surface, PREVIEW_TICK, a_px, b_px, tick_w)
        end = np.array([scene.s + length])
        p = self._px(self._world(end, -scene.y_max - 0.3))[0]
        q = self._px(self._world(end, scene.y_max + 0.3))[0]
        pygame.draw.line(self.surface, PREVIEW, p, q, 3 * tick_w)

    def _draw_trail(self, scene: SceneState) -> None:
        """The ego's recent path, coloured by :data:`TRAIL_COLORS`."""
        trail = scene.trail
        if len(trail) < 2:
            return
        px = self._px(np.array([(p[0], p[1]) for p in trail]))
        codes = [p[2] for p in trail]
        width = max(2, round(0.15 * self.scaling))
        start = 0
        for i in range(1, len(px) + 1):
            if i == len(px) or codes[i] != codes[start]:
                segment = px[max(start - 1, 0) : i]
                if len(segment) >= 2:
                    pygame.draw.lines(
                        self.surface, TRAIL_COLORS[codes[start]], False, segment, width
                    )
                start = i

    def _text(self, text: str, pos: tuple[int, int], font=None, color=TEXT) -> int:
        image = (font or self._font).render(text, True, color)
        self.surface.blit(image, pos)
        return image.get_height()

    def hud_lines(self, scene: SceneState) -> list[tuple[str, tuple[int, int, int]]]:
        """The HUD's text lines and their colours: time and arc length, ``y``, steering, then
        ``u - k``, ``h`` and ``T_s`` with a filter ("no safety filter" without), and the early
        departure warning when the scene has one (:func:`departure_warning`)."""
        info = scene.filter_info
        y = float(scene.x[0])
        u = scene.u
        lines = [
            f"t = {scene.t:6.2f} s    s = {scene.s:6.1f} m",
            f"y = {y:+.3f} m   (|y| <= {scene.y_max:g} m)",
            f"steering u = {_fmt(u, '+.4f')} rad  (|u| <= {scene.u_max:g})",
        ]
        if info.get("filter") is None:
            lines.append("no safety filter: u = legacy input k")
        else:
            du = u - info.get("u_legacy", math.nan)
            lines += [
                f"u - k = {_fmt(du, '+.4f')} rad",
                f"h = {_fmt(info.get('h', math.nan), '.3f', ' m')}    "
                f"T_s = {_fmt(info.get('stopping_time'), '.2f', ' s')}",
            ]
        out = [(text, TEXT) for text in lines]
        warning = departure_warning(scene)
        if warning is not None:
            out.append((f"DEPARTURE WARNING: leaves the band in {warning:.2f} s", WARNING))
        return out

    def _draw_hud(self, scene: SceneState) -> None:
        info = scene.filter_info
        y = float(scene.x[0])
        pairs = self.hud_lines(scene)
        lines = [text for text, _ in pairs]
        colors = [color for _, color in pairs]
        pad = max(6, self.height // 90)
        line_h = self._font.get_linesize()
        small_h = self._font_small.get_linesize()
        title_h = self._font_title.get_linesize() if self.label else 0
        box_w = max(self._font.size(text)[0] for text in lines) + 2 * pad
        box_w = max(box_w, self._font_small.size(self._chart_label(scene))[0] + 2 * pad)
        if self.label:
            box_w = max(box_w, self._font_title.size(self.label)[0] + 2 * pad)
        gauge_h = line_h
        chart_h = 3 * line_h if len(scene.trail) > 1 else 0
        box_h = title_h + len(lines) * line_h + gauge_h + small_h + 3 * pad
        if chart_h:
            box_h += small_h + chart_h + pad
        panel = pygame.Surface((box_w, box_h), pygame.SRCALPHA)
        panel.fill(HUD_BG)
        self.surface.blit(panel, (pad, pad))
        cursor = 2 * pad
        if self.label:
            self._text(self.label, (2 * pad, cursor), self._font_title)
            cursor += title_h
        for text, color in zip(lines, colors, strict=True):
            self._text(text, (2 * pad, cursor), color=color)
            cursor += line_h
        cursor += pad // 2
        self._draw_gauge(scene, 2 * pad, cursor, box_w - 2 * pad, gauge_h - 2)
        cursor += gauge_h + small_h + pad // 2
        if chart_h:
            self._draw_chart(scene, 2 * pad, cursor + small_h, box_w - 2 * pad, chart_h)
        badge = None
        if scene.off_road:
            badge = ("OFF ROAD", ALERT)
        elif info.get("feasible") is False:
            badge = ("FILTER ACTIVE (infeasible: braking)", ALERT)
        elif info.get("intervened"):
            badge = ("FILTER ACTIVE", ALERT)
        elif abs(y) > scene.y_max + 1e-9:
            badge = ("OUTSIDE CORRIDOR", TRAIL_OUTSIDE)
        if badge is not None:
            image = self._font_big.render(badge[0], True, (255, 255, 255))
            w, hh = image.get_size()
            x0, y0 = self.width - w - 4 * pad, 2 * pad
            if x0 - pad < box_w + 2 * pad:  # would cover the HUD: put it below
                x0, y0 = 2 * pad, box_h + 3 * pad
            pygame.draw.rect(
                self.surface,
                badge[1],
                (x0 - pad, y0 - pad // 2, w + 2 * pad, hh + pad),
                border_radius=pad,
            )
            self.surface.blit(image, (x0, y0))

    def _draw_gauge(self, scene: SceneState, x0: int, y0: int, w: int, h: int) -> None:
        """Lateral offset gauge: the road between its edges, the corridor, the ego's ``y``, and
        below it the scale (m; left of travel, ``y > 0``, on the left)."""
        right, left = scene.road.edge_offsets
        span = max(abs(right), abs(left), scene.y_max * 1.5)

        def px(lat: float) -> int:  # left of travel drawn on the left
            return int(x0 + w * 0.5 * (1.0 - lat / span))

        pygame.draw.rect(self.surface, ASPHALT, (x0, y0, w, h))
        c0, c1 = px(scene.y_max), px(-scene.y_max)
        pygame.draw.rect(self.surface, CORRIDOR_BAND, (c0, y0, max(1, c1 - c0), h))
        for lat in (scene.y_max, -scene.y_max):
            pygame.draw.line(self.surface, CORRIDOR, (px(lat), y0), (px(lat), y0 + h - 1), 2)
        pygame.draw.line(self.surface, TEXT, (px(0.0), y0), (px(0.0), y0 + h - 1), 1)
        y = float(scene.x[0])
        color = TRAIL_OUTSIDE if abs(y) > scene.y_max + 1e-9 else TRAIL_FREE
        xm = min(max(px(y), x0), x0 + w - 1)
        pygame.draw.rect(self.surface, color, (xm - 2, y0 - 2, 5, h + 4))
        marks = [(span, f"+{span:g}"), (scene.y_max, f"+{scene.y_max:g}"), (0.0, "0")]
        marks += [(-scene.y_max, f"-{scene.y_max:g}"), (-span, f"-{span:g}")]
        for lat, text in marks:
            image = self._font_small.render(text, True, SCALE_TEXT)
            col = min(max(px(lat) - image.get_width() // 2, x0), x0 + w - image.get_width())
            self.surface.blit(image, (col, y0 + h + 1))

    @staticmethod
    def _chart_label(scene: SceneState) -> str:
        return f"y (m), last {scene.trail_seconds:g} s, now at the right"

    def _draw_chart(self, scene: SceneState, x0: int, y0: int, w: int, h: int) -> None:
        """``y`` over the trail's time window (newest on the right), with ``+-y_max``; its
        label above it and the values of its lines in a margin on the left, where the trace
        never goes."""
        ys = np.array([p[3] for p in scene.trail])
        span = max(1.6 * scene.y_max, float(np.max(np.abs(ys))) * 1.1)
        n_max = max(2, scene.trail_capacity)
        label = self._font_small.render(self._chart_label(scene), True, SCALE_TEXT)
        self.surface.blit(label, (x0, y0 - label.get_height() - 1))
        margin = self._font_small.size(f"+{scene.y_max:g}")[0] + 4
        x0, w = x0 + margin, w - margin
        pygame.draw.rect(self.surface, (40, 44, 50), (x0, y0, w, h))

        def row(value: float) -> int:  # y > 0 (left of travel) up
            return int(y0 + 0.5 * h * (1.0 - value / span))

        pygame.draw.line(self.surface, (90, 96, 104), (x0, row(0.0)), (x0 + w - 1, row(0.0)), 1)
        for bound in (scene.y_max, -scene.y_max):
            pygame.draw.line(self.surface, CORRIDOR, (x0, row(bound)), (x0 + w - 1, row(bound)), 1)
            image = self._font_small.render(f"{bound:+g}", True, SCALE_TEXT)
            self.surface.blit(image, (x0 - margin, row(bound) - image.get_height() // 2))
        cols = x0 + w - 1 - (len(ys) - 1 - np.arange(len(ys))) * (w - 1) / (n_max - 1)
        rows = y0 + 0.5 * h * (1.0 - ys / span)
        pts = np.column_stack((cols, rows)).astype(np.int64).tolist()
        pygame.draw.lines(self.surface, TEXT, False, pts, 2)

    # -- output ----------------------------------------------------------------------------------

    def render(self, scene: SceneState) -> np.ndarray:
        """The frame as an RGB array (height, width, 3) uint8."""
        self.draw(scene)
        data = bytearray(pygame.image.tobytes(self.surface, "RGB"))
        return np.frombuffer(data, dtype=np.uint8).reshape(self.height, self.width, 3)

    def render_raw(self, scene: SceneState) -> tuple[bytes, str]:
        """The frame as raw bytes and their ffmpeg pixel format (see :func:`raw_frame`)."""
        self.draw(scene)
        return raw_frame(self.surface)


#: SDL video drivers that draw into memory, not into a window.
WINDOWLESS_DRIVERS = ("dummy", "offscreen")


def no_display_reason() -> str | None:
    """Why no window can open in this process (None: there seems to be a display).

    ``SDL_VIDEODRIVER`` set to one of :data:`WINDOWLESS_DRIVERS` draws without a window; left
    unset on an X11/Wayland platform (not Windows or macOS), a window needs ``DISPLAY`` or
    ``WAYLAND_DISPLAY``. Any other ``SDL_VIDEODRIVER`` is trusted (SDL reports its failures when
    the window opens: :class:`SceneWindow`).
    """
    driver = os.environ.get("SDL_VIDEODRIVER", "").strip().lower()
    if driver in WINDOWLESS_DRIVERS:
        return f"SDL_VIDEODRIVER={driver} draws without a window"
    if driver or sys.platform in ("win32", "darwin"):
        return None
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return "neither DISPLAY nor WAYLAND_DISPLAY is set"
    return None


class SceneWindow:
    """A pygame window of ``size = (width, height)`` px showing frames at most ``fps`` per second.

    Raises :class:`~prevlane.errors.ConfigurationError` if SDL cannot open a real window.
    Closing the window (its close button) stops the display: later frames are dropped. pygame
    has one display per process, so environments in ``human`` mode share it, and closing one
    closes it for all.
    """

    def __init__(self, size: tuple[int, int], fps: float, title: str | None = None) -> None:
        hint = "use render_mode='rgb_array' for offscreen frames"
        try:
            pygame.display.init()
            driver = pygame.display.get_driver()
            if driver in WINDOWLESS_DRIVERS:
                pygame.display.quit()
                raise ConfigurationError(
                    f"render_mode='human' opens a window, but SDL found no display (it chose its "
                    f"{driver!r} video driver); {hint}"
                )
            pygame.display.set_caption(title or "prevlane/LaneKeeping-v0")
            self.screen = pygame.display.set_mode(size)
        except pygame.error as exc:
            raise ConfigurationError(
                f"render_mode='human' could not open a window ({exc}); {hint}"
            ) from None
        self.fps = fps
        self.open = True
        self._clock = pygame.time.Clock()

    def show(self, frame: pygame.Surface) -> None:
        """Show ``frame``, handle the window's events, then wait for the next frame's time."""
        if self.open and not pygame.display.get_init():  # closed by another window's owner
            self.open = False
        if not self.open:
            return
        if any(event.type == pygame.QUIT for event in pygame.event.get()):
            self.close()
            return
        self.screen.blit(frame, (0, 0))
        pygame.display.flip()
        self._clock.tick(self.fps)

    def close(self) -> None:
        """Close the window (``pygame.display.quit``; fonts stay usable)."""
        if self.open:
            self.open = False
            pygame.display.quit()


def raw_frame(surface: pygame.Surface) -> tuple[bytes, str]:
    """The pixels of ``surface`` as bytes and the ffmpeg ``pix_fmt`` that reads them.

    A 32-bit surface without row padding is copied as it is (``bgr0`` or ``rgb0``: about 1 ms
    for 1280 x 720, against 8 ms for a conversion to packed RGB); anything else is converted to
    ``rgb24``.
    """
    fmt = _ffmpeg_format(surface)
    if fmt is not None:
        return surface.get_buffer().raw, fmt
    return pygame.image.tobytes(surface, "RGB"), "rgb24"


def _ffmpeg_format(surface: pygame.Surface) -> str | None:
    if surface.get_bytesize() != 4 or surface.get_pitch() != 4 * surface.get_width():
        return None
    masks = tuple(surface.get_masks()[:3])
    little = sys.byteorder == "little"
    if masks == (0xFF0000, 0xFF00, 0xFF):
        return "bgr0" if little else "0rgb"
    if masks == (0xFF, 0xFF00, 0xFF0000):
        return "rgb0" if little else "0bgr"
    return None
