"""Top-down rendering of the trailer site: shore, ramp, trailer, loading zone, boats, tracks and wind.

Coordinates are the trailer frame (DESIGN.md section 2), drawn with x to the right and y up; the view
follows the boats and their tracks, with square metres.

:class:`Renderer` (what the envs use) draws a 640x480 frame in a few milliseconds: the static scene of a
view (water, ramp, shore, guide-ons, loading zone, axes, ticks and labels) is drawn once and kept, and
each frame restores it and draws only the moving parts (tracks, hulls, wind, title). Shapes go through
matplotlib's Agg rasteriser (the same anti-aliasing and line widths as a matplotlib figure) without
matplotlib's artists, and text is rasterised by FreeType through matplotlib's font (DejaVu Sans) and
placed as matplotlib places it. :class:`MatplotlibRenderer` draws the same picture as a matplotlib
figure (~0.2 s per frame): the reference the fast one is tested against.

``render_mode="human"`` shows the frames in a pygame window (``pip install "atls-gym[human]"``); without a
display it warns once and draws nothing (:func:`human_window_available`).
"""

from __future__ import annotations

import importlib.util
import math
import os
import sys
import warnings
from functools import lru_cache
from typing import Any, Sequence

import cv2
import numpy as np

from .params import BoatParams
from .trailer import TrailerParams, guide_on_outlines

__all__ = ["Renderer", "MatplotlibRenderer", "hull_outline", "view_limits", "RENDER_MODES",
           "human_render_available", "human_window_available"]


def human_render_available() -> bool:
    """Whether ``render_mode="human"`` can work here: pygame is installed (the ``human`` extra)."""
    try:
        return importlib.util.find_spec("pygame") is not None
    except ValueError:  # pygame in sys.modules without a spec (e.g. set to None to hide it)
        return False


RENDER_MODES: list[str] = (["human"] if human_render_available() else []) + ["rgb_array"]
"""The render modes of the single env: ``"human"`` only where pygame is installed, so that Gymnasium's
``check_env`` (which renders every declared mode) passes on an install without the ``human`` extra."""

HUMAN_NEEDS_PYGAME = 'render_mode="human" needs pygame: pip install "atls-gym[human]"'

_warned_no_display = False


def human_window_available() -> bool:
    """Whether a ``human`` window can open: a display exists (``DISPLAY``/``WAYLAND_DISPLAY`` on Linux; any on
    macOS and Windows) or ``SDL_VIDEODRIVER`` names a driver (e.g. ``dummy`` for offscreen). Without one it
    warns once per process, and the env draws nothing: rendering offscreen for nobody costs a frame per step.
    """
    global _warned_no_display
    if os.environ.get("SDL_VIDEODRIVER") or sys.platform in ("win32", "darwin") \
            or os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return True
    if not _warned_no_display:
        _warned_no_display = True
        warnings.warn('render_mode="human": no display (DISPLAY and WAYLAND_DISPLAY are unset), so no window '
                      'opens and nothing is drawn; use render_mode="rgb_array" for frames, or set '
                      "SDL_VIDEODRIVER=dummy to draw offscreen", RuntimeWarning, stacklevel=3)
    return False


def hull_outline(x: float, y: float, psi: float, p: BoatParams) -> np.ndarray:
    """Hull outline (pontoon: a rectangle with a tapered bow), closed polygon (k, 2) in the trailer frame."""
    stern = p.bow_offset - p.loa
    hb = 0.5 * p.beam
    taper = p.bow_offset - 0.12 * p.loa
    body = np.array([[stern, hb], [taper, hb], [p.bow_offset, 0.5 * hb], [p.bow_offset, -0.5 * hb],
                     [taper, -hb], [stern, -hb], [stern, hb]])
    c, s = math.cos(psi), math.sin(psi)
    return np.column_stack([x + c * body[:, 0] - s * body[:, 1], y + s * body[:, 0] + c * body[:, 1]])


def view_limits(poses: Sequence[Sequence[float]], tracks: Sequence[np.ndarray], trailer: TrailerParams,
                width: int, height: int) -> tuple[tuple[float, float], tuple[float, float]]:
    """The view ((x0, x1), (y0, y1)) [m]: the boats, their tracks and the trailer site with an 8 m margin,
    widened to the frame's aspect ratio so that metres are square."""
    t = trailer
    pts = [np.asarray(tr, dtype=float).reshape(-1, 2) for tr in tracks if len(tr)]
    pts.append(np.array([[x, y] for x, y, _ in poses]).reshape(-1, 2))
    pts.append(np.array([[-t.zone_length - 5.0, -10.0], [t.shore_x + 8.0, 10.0]]))
    allpts = np.concatenate(pts)
    lo, hi = allpts.min(axis=0) - 8.0, allpts.max(axis=0) + 8.0
    hi[0] = max(hi[0], t.shore_x + 8.0)
    span = max((hi[0] - lo[0]) / width, (hi[1] - lo[1]) / height)
    cx, cy = (lo + hi) / 2
    return ((float(cx - span * width / 2), float(cx + span * width / 2)),
            (float(cy - span * height / 2), float(cy + span * height / 2)))


# The picture, in matplotlib's units (points; 100 dpi), shared by both renderers.
_DPI = 100
_AXES = (0.1, 0.1, 0.87, 0.84)           # left, bottom, width, height (figure fractions)
_WATER, _RAMP, _SHORE, _RAIL = "#3d7ab8", "#9fb4c2", "#c8b27d", "#222222"
_ZONE, _WIND, _HULL = "#ffd24d", "#7b2cbf", "#f2f2f2"
_XLABEL, _YLABEL = "x [m] (trailer frame, up the ramp)", "y [m]"


@lru_cache(maxsize=64)
def _rgba(color: str, alpha: float = 1.0) -> tuple[float, float, float, float]:
    from matplotlib.colors import to_rgba

    return to_rgba(color, alpha)


class _Font:
    """Single-line text in matplotlib's default font, rasterised by FreeType (matplotlib's ``FT2Font``, with
    its hinting) and placed as matplotlib's ``Text`` places it: the same layout box (line ascent/descent
    at least the font's own), alignments and pixel rounding as its Agg backend. A string is composed from
    glyphs rendered once each at the advances FreeType lays them out with (kerning left out: the labels'
    characters have no kerning pairs in DejaVu Sans), so a title that changes every frame costs no
    FreeType call."""

    def __init__(self, dpi: float) -> None:
        from matplotlib.backends.backend_agg import get_hinting_flag
        from matplotlib.font_manager import FontProperties, findfont, get_font

        self.dpi = dpi
        self._font = get_font(findfont(FontProperties()))
        self._flags = get_hinting_flag()
        os2 = self._font.get_sfnt_table("OS/2")
        units = self._font.get_sfnt_table("head")["unitsPerEm"]
        self._ascent_em = os2["sTypoAscender"] / units
        self._descent_em = -os2["sTypoDescender"] / units

    @lru_cache(maxsize=1024)
    def glyph(self, char: str, size: float) -> tuple[np.ndarray, int, int, float, float]:
        """(coverage (h, w) in [0, 1], x offset of its first column from the pen [px], descent [rows],
        advance [px], ascent [px]) of one character (FreeType's hinted metrics)."""
        font = self._font
        font.clear()
        font.set_size(size, self.dpi)
        font.set_text(char, 0.0, flags=self._flags)
        font.draw_glyphs_to_bitmap(antialiased=True)
        image = np.asarray(font.get_image(), dtype=np.float32) / np.float32(255.0)
        advance = font.load_char(ord(char), flags=self._flags).horiAdvance / 64.0
        height, descent = font.get_width_height()[1] / 64.0, font.get_descent() / 64.0
        return image, font.get_bitmap_offset()[0] // 64, round(descent), advance, height - descent

    @lru_cache(maxsize=4096)
    def text(self, text: str, size: float) -> tuple[np.ndarray, int, float, float, float]:
        """(coverage image, its rows above the baseline, width, ink ascent, ink descent [px]) of a string."""
        glyphs = [self.glyph(c, size) for c in text]
        above = max(g[0].shape[0] - g[2] for g in glyphs)
        below = max(g[2] for g in glyphs)
        # Matplotlib's Agg puts each glyph's bitmap at the pixel its ink starts in, at the hinted advances.
        pen, right = 0.0, 1
        places = []
        for image, xo, desc, advance, _ in glyphs:
            col = round(pen) + xo
            places.append((col, above - (image.shape[0] - desc)))
            right = max(right, col + image.shape[1])
            pen += advance
        width = sum(g[3] for g in glyphs)
        canvas = np.zeros((above + below, right), dtype=np.float32)
        for (image, *_), (col, row) in zip(glyphs, places):
            h, w = image.shape
            np.maximum(canvas[row:row + h, col:col + w], image, out=canvas[row:row + h, col:col + w])
        return canvas, above, width, max(g[4] for g in glyphs), float(below)

    def box(self, text: str, size: float) -> tuple[float, float, float]:
        """(width, line ascent, line descent) [px] of ``text`` as matplotlib lays it out."""
        _, _, w, a, d = self.text(text, size)
        scale = size * self.dpi / 72.0
        return w, max(a, self._ascent_em * scale), max(d, self._descent_em * scale)

    def draw(self, rgba: np.ndarray, text: str, x: float, y: float, size: float, color: str, ha: str = "left",
             va: str = "baseline", rotation: int = 0) -> tuple[float, float, float, float]:
        """Blend ``text`` into ``rgba`` (an (H, W, 4) uint8 frame) anchored at display point (x, y) (pixels,
        y up) with matplotlib's alignments; ``rotation`` 0 or 90 (then anchored as ``rotation_mode="anchor"``).
        Returns the layout box (x0, y0, x1, y1) in display pixels, as ``Text.get_window_extent``."""
        if not text:
            return x, y, x, y
        image, above, _, _, _ = self.text(text, size)
        w, a, d = self.box(text, size)
        dx = {"left": 0.0, "center": w / 2, "right": w}[ha]
        dy = {"bottom": -(a + d), "top": 0.0, "center": -(a + d) / 2, "baseline": -a,
              "center_baseline": -a / 2}[va]
        height = rgba.shape[0]
        if rotation == 0:
            bx, by = x - dx, y - a - dy                      # baseline start, display coordinates
            left, top = round(bx), math.ceil(height - by) - above
            box = (bx, by - d, bx + w, by + a)
        elif rotation == 90:
            # Laid out horizontally, then turned a quarter counter-clockwise about the anchor: the baseline
            # runs up from (x + a + dy, y - dx), the ascent to its left.
            bx, by = x + a + dy, y - dx
            left, top = round(bx) + 1 - above, math.ceil(height - by) - 1 - image.shape[1]
            image = np.rot90(image)
            box = (bx - a, by, bx + d, by + w)
        else:
            raise ValueError(f"rotation must be 0 or 90, got {rotation!r}")
        if color == "black":   # black ink only darkens: over the white margins this is the blend itself
            _darken(rgba, self.ink(text, size, rotation), left, top)
        else:
            _blend(rgba, image, left, top, _rgba(color))
        return box

    @lru_cache(maxsize=4096)
    def ink(self, text: str, size: float, rotation: int) -> np.ndarray:
        """Black ``text`` over white, (h, w) uint8 (rotated as :meth:`draw` rotates it)."""
        image = self.text(text, size)[0]
        return np.rot90(255 - (image * 255.0 + 0.5).astype(np.uint8), rotation // 90)


@lru_cache(maxsize=1)
def _font() -> _Font:
    return _Font(_DPI)


def _blend(rgba: np.ndarray, coverage: np.ndarray, left: int, top: int, color: tuple[float, ...]) -> None:
    """``rgba[top:, left:] = colour over it`` with ``coverage`` as the alpha (clipped to the frame)."""
    h, w = coverage.shape
    y0, x0 = max(top, 0), max(left, 0)
    y1, x1 = min(top + h, rgba.shape[0]), min(left + w, rgba.shape[1])
    if y0 >= y1 or x0 >= x1:
        return
    alpha = coverage[y0 - top:y1 - top, x0 - left:x1 - left, None] * color[3]
    region = rgba[y0:y1, x0:x1, :3]
    ink = np.array(color[:3], dtype=np.float32) * 255.0
    region[...] = (region * (1.0 - alpha) + ink * alpha + 0.5).astype(np.uint8)


@lru_cache(maxsize=16)
def _locator(nbins: int) -> Any:
    """Matplotlib's AutoLocator for an axis with room for ``nbins`` ticks."""
    from matplotlib.ticker import MaxNLocator

    return MaxNLocator(nbins=nbins, steps=[1, 2, 2.5, 5, 10])


@lru_cache(maxsize=4096)
def _tick_labels(locs: tuple[float, ...]) -> list[str]:
    """ScalarFormatter's labels for ``locs`` (no offset: every view spans tens of metres about the trailer)."""
    from matplotlib.ticker import ScalarFormatter

    fmt = ScalarFormatter()
    fmt.create_dummy_axis()
    fmt.axis.set_view_interval(min(locs, default=0.0), max(locs, default=1.0))
    return fmt.format_ticks(list(locs))


def _darken(rgba: np.ndarray, ink: np.ndarray, left: int, top: int) -> None:
    """``rgba[top:, left:] = min(rgba, ink)`` per channel (clipped to the frame)."""
    h, w = ink.shape
    y0, x0 = max(top, 0), max(left, 0)
    y1, x1 = min(top + h, rgba.shape[0]), min(left + w, rgba.shape[1])
    if y0 < y1 and x0 < x1:
        region = rgba[y0:y1, x0:x1, :3]
        np.minimum(region, ink[y0 - top:y1 - top, x0 - left:x1 - left, None], out=region)


class Renderer:
    """Draws frames of size ``width`` x ``height`` pixels (RGB uint8) in a few milliseconds.

    The picture is :class:`MatplotlibRenderer`'s. Per view (it changes when a boat or its track reaches past
    the previous one) the static scene is rasterised once; per frame only the tracks, hulls, wind arrow and
    title are drawn on it.
    """

    def __init__(self, params: BoatParams, trailer: TrailerParams, width: int = 640, height: int = 480) -> None:
        from matplotlib.backends.backend_agg import RendererAgg
        from matplotlib.transforms import Bbox

        self.params, self.trailer = params, trailer
        self.width, self.height = int(width), int(height)
        self._agg = RendererAgg(self.width, self.height, _DPI)
        self._font = _font()
        left, bottom, w, h = _AXES
        self._axes = Bbox.from_bounds(left * self.width, bottom * self.height, w * self.width, h * self.height)
        self._frame_box = Bbox.from_bounds(0, 0, self.width, self.height)
        self._view: tuple[tuple[float, float], tuple[float, float]] | None = None
        self._background: Any = None
        self._data: Any = None
        self._window: Any = None
        self._clock: Any = None

    # ---------------------------------------------------------------------------------------------- drawing
    def _pt(self, points: float) -> float:
        return points * _DPI / 72.0

    def _gc(self, color: str | None, lw: float, *, alpha: float = 1.0, clip: bool = True,
            dashes: tuple[float, list[float]] | None = None, join: str = "miter", cap: str = "butt") -> Any:
        gc = self._agg.new_gc()
        if color is not None:
            gc.set_foreground(_rgba(color, alpha), isRGBA=True)
        gc.set_linewidth(lw if color is not None else 0.0)
        gc.set_antialiased(True)
        gc.set_joinstyle(join)
        gc.set_capstyle(cap)
        if dashes is not None:
            gc.set_dashes(*dashes)
        if clip:
            gc.set_clip_rectangle(self._axes)
        return gc

    def _path(self, vertices: np.ndarray, face: str | None, edge: str | None, lw: float = 1.0, *,
              closed: bool = True, alpha: float = 1.0, **gc_kwargs: Any) -> None:
        from matplotlib.path import Path

        vertices = np.asarray(vertices, dtype=float)
        path = Path(np.vstack([vertices, vertices[:1]]), closed=True) if closed else Path(vertices)
        gc = self._gc(edge, lw, alpha=alpha, **gc_kwargs)
        self._agg.draw_path(gc, path, self._data, None if face is None else _rgba(face, alpha))
        gc.restore()

    def _rect(self, x: float, y: float, w: float, h: float, face: str | None, edge: str | None,
              lw: float = 1.0, **gc_kwargs: Any) -> None:
        self._path(np.array([[x, y], [x + w, y], [x + w, y + h], [x, y + h]]), face, edge, lw, **gc_kwargs)

    def _segments(self, segments: list[tuple[tuple[float, float], tuple[float, float]]], color: str, lw: float,
                  cap: str = "butt", join: str = "miter") -> None:
        """Straight line segments in display pixels, one path (spines, ticks, the docking point's cross)."""
        from matplotlib.path import Path
        from matplotlib.transforms import IdentityTransform

        verts = np.array(segments, dtype=float).reshape(-1, 2)
        codes = np.tile([Path.MOVETO, Path.LINETO], len(segments)).astype(Path.code_type)
        gc = self._gc(color, lw, clip=False, cap=cap, join=join)
        self._agg.draw_path(gc, Path(verts, codes), IdentityTransform(), None)
        gc.restore()

    def _draw_background(self, view: tuple[tuple[float, float], tuple[float, float]]) -> None:
        """The static scene of ``view``: water, ramp, shore, trailer, zone, axes, ticks, labels."""
        from matplotlib.path import Path
        from matplotlib.transforms import Affine2D, IdentityTransform

        (x0, x1), (y0, y1) = view
        ax, agg, font = self._axes, self._agg, self._font
        self._data = (Affine2D().translate(-x0, -y0).scale(ax.width / (x1 - x0), ax.height / (y1 - y0))
                      .translate(ax.x0, ax.y0))
        buf = np.asarray(agg.buffer_rgba())
        buf[...] = 255                                        # the figure: white
        gc = self._gc(None, 0.0, clip=False)
        corners = [[ax.x0, ax.y0], [ax.x1, ax.y0], [ax.x1, ax.y1], [ax.x0, ax.y1], [ax.x0, ax.y0]]
        agg.draw_path(gc, Path(corners, closed=True), IdentityTransform(), _rgba(_WATER))
        gc.restore()
        p, t = self.params, self.trailer
        half_w = 0.5 * p.beam + t.clearance
        self._rect(-t.length, y0, t.length + t.shore_x, y1 - y0, _RAMP, _RAMP)
        self._rect(t.shore_x, y0, x1 - t.shore_x, y1 - y0, _SHORE, _SHORE)
        self._rect(-t.length, -half_w, t.length, 2 * half_w, _WATER, _WATER)
        self._rect(-t.zone_length, -t.zone_half_width, t.zone_length, 2 * t.zone_half_width, None, _ZONE, 1.2,
                   dashes=(0.0, [3.7 * 1.2, 1.6 * 1.2]))       # "--" scaled by the line width, as matplotlib
        for outline in guide_on_outlines(p.beam, t):
            self._path(outline, _RAIL, _RAIL)
        # The docking point: an "x" marker of 8 points, its centre snapped to a pixel's as matplotlib's markers.
        cx, cy = (math.floor(v) + 0.5 for v in self._data.transform((0.0, 0.0)))
        r = self._pt(8.0) / 2
        self._segments([((cx - r, cy - r), (cx + r, cy + r)), ((cx - r, cy + r), (cx + r, cy - r))], "red", 1.0)
        # Spines, ticks and their labels, the axis labels, with matplotlib's default sizes and pads.
        self._segments([((ax.x0, ax.y0), (ax.x0, ax.y1)), ((ax.x1, ax.y0), (ax.x1, ax.y1)),
                        ((ax.x0, ax.y0), (ax.x1, ax.y0)), ((ax.x0, ax.y1), (ax.x1, ax.y1))], "black", 0.8,
                       cap="projecting")
        tick, pad = self._pt(3.5), self._pt(3.5 + 3.5)
        ticks: list[tuple[tuple[float, float], tuple[float, float]]] = []
        bottom, left = ax.y0, ax.x0
        for axis, lo, hi, length in (("x", x0, x1, ax.width), ("y", y0, y1, ax.height)):
            # AutoLocator's tick count: as many as fit labels 3 (x) or 2 (y) font sizes apart, at most 9.
            nbins = int(np.clip(math.floor(length / _DPI * 72 / (10.0 * (3 if axis == "x" else 2))), 1, 9))
            eps = 1e-10 * (hi - lo)
            locs = tuple(float(v) for v in _locator(nbins).tick_values(lo, hi) if lo - eps <= v <= hi + eps)
            for v, label in zip(locs, _tick_labels(locs)):
                if axis == "x":
                    px = float(self._data.transform((v, 0.0))[0])
                    ticks.append(((px, ax.y0), (px, ax.y0 - tick)))
                    bottom = min(bottom, font.draw(buf, label, px, ax.y0 - pad, 10.0, "black", "center", "top")[1])
                else:
                    py = float(self._data.transform((0.0, v))[1])
                    ticks.append(((ax.x0, py), (ax.x0 - tick, py)))
                    left = min(left, font.draw(buf, label, ax.x0 - pad, py, 10.0, "black", "right",
                                               "center_baseline")[0])
        if ticks:
            self._segments(ticks, "black", 0.8)
        font.draw(buf, _XLABEL, (ax.x0 + ax.x1) / 2, bottom - self._pt(4.0), 10.0, "black", "center", "top")
        font.draw(buf, _YLABEL, left - self._pt(4.0), (ax.y0 + ax.y1) / 2, 10.0, "black", "center", "bottom",
                  rotation=90)
        self._background = agg.copy_from_bbox(self._frame_box)
        self._view = view

    def frame(self, poses: Sequence[Sequence[float]], tracks: Sequence[np.ndarray], wind: tuple[float, float],
              title: str = "") -> np.ndarray:
        """An RGB frame (height, width, 3) of the boats at ``poses`` [(x, y, psi)], their ``tracks`` [(k, 2)
        arrays of CG positions] and the true ``wind`` (speed m/s, from rad)."""
        view = view_limits(poses, tracks, self.trailer, self.width, self.height)
        if view != self._view:
            self._draw_background(view)
        else:
            self._agg.restore_region(self._background)
        for tr in tracks:
            tr = np.asarray(tr, dtype=float).reshape(-1, 2)
            if len(tr) > 1:
                self._path(tr, None, "white", 1.0, closed=False, alpha=0.8, cap="projecting", join="round")
        for x, y, psi in poses:
            self._path(hull_outline(x, y, psi, self.params)[:-1], _HULL, "black", 1.0)
        buf = np.asarray(self._agg.buffer_rgba())
        (x0, x1), (y0, y1) = view
        speed, wind_from = wind
        if speed > 0:
            self._wind_arrow(x0, x1, y0, y1, float(speed), float(wind_from))
            ox, oy = x0 + 0.12 * (x1 - x0), y1 - 0.14 * (y1 - y0)
            px, py = self._data.transform((ox, oy + 0.04 * (y1 - y0)))
            self._font.draw(buf, f"wind {speed:.1f} m/s", px, py, 8.0, _WIND, ha="center")
        ax = self._axes
        self._font.draw(buf, title, (ax.x0 + ax.x1) / 2, ax.y1 + self._pt(6.0), 9.0, "black", ha="center")
        return cv2.cvtColor(buf, cv2.COLOR_RGBA2RGB)   # (numpy's strided copy is ~10x slower)

    def _wind_arrow(self, x0: float, x1: float, y0: float, y1: float, speed: float, wind_from: float) -> None:
        """Matplotlib's ``annotate`` arrow ``-|>`` (lw 2, shrunk 2 points at both ends) in the top-left corner,
        pointing where the wind blows to, its length proportional to the speed (capped at 15 m/s)."""
        from matplotlib.patches import ArrowStyle
        from matplotlib.path import Path
        from matplotlib.transforms import IdentityTransform

        ox, oy = x0 + 0.12 * (x1 - x0), y1 - 0.14 * (y1 - y0)
        scale = 0.012 * (x1 - x0) * min(speed, 15.0)
        tail = self._data.transform((ox, oy))
        head = self._data.transform((ox - scale * math.cos(wind_from), oy - scale * math.sin(wind_from)))
        vec = head - tail
        length = float(np.hypot(*vec))
        shrink = self._pt(2.0)
        if length <= 2 * shrink:
            return
        unit = vec / length
        a, b = tail + unit * shrink, head - unit * shrink
        # ArrowStyle's own head geometry, at annotate's mutation scale (the 10-point text size).
        style = ArrowStyle("-|>")
        paths, fillable = style(Path(np.array([a, b])), self._pt(10.0), self._pt(2.0), 1.0)
        ident = IdentityTransform()
        for path, fill in zip(paths, fillable):
            gc = self._gc(_WIND, 2.0, clip=False, join="round", cap="butt")
            self._agg.draw_path(gc, path, ident, _rgba(_WIND) if fill else None)
            gc.restore()

    # ------------------------------------------------------------------------------------------------ human
    def show(self, frame: np.ndarray, fps: float) -> None:
        """Show a frame in a pygame window (``render_mode="human"``)."""
        try:
            import pygame
        except ImportError as exc:  # pragma: no cover - depends on the install
            from gymnasium.error import DependencyNotInstalled

            raise DependencyNotInstalled(HUMAN_NEEDS_PYGAME) from exc
        if self._window is None:
            pygame.init()
            pygame.display.init()
            self._window = pygame.display.set_mode((frame.shape[1], frame.shape[0]))
            pygame.display.set_caption("ATLS-Gym: TrailerLoading-v0")
            self._clock = pygame.time.Clock()
        surface = pygame.surfarray.make_surface(np.transpose(frame, (1, 0, 2)))
        self._window.blit(surface, (0, 0))
        pygame.event.pump()
        pygame.display.flip()
        self._clock.tick(fps)

    def close(self) -> None:
        if self._window is not None:
            import pygame

            pygame.display.quit()
            pygame.quit()
            self._window = None


class MatplotlibRenderer:
    """The same picture as a matplotlib figure with its artists (~0.2 s per frame on two cores): the reference
    :class:`Renderer` is tested against. Its own Agg canvas: no pyplot, the process's backend is left alone."""

    def __init__(self, params: BoatParams, trailer: TrailerParams, width: int = 640, height: int = 480) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self.params, self.trailer = params, trailer
        self.width, self.height = width, height
        self.figure = Figure(figsize=(width / _DPI, height / _DPI), dpi=_DPI)
        self.canvas = FigureCanvasAgg(self.figure)
        self.ax = self.figure.add_axes(_AXES)

    def frame(self, poses: Sequence[Sequence[float]], tracks: Sequence[np.ndarray], wind: tuple[float, float],
              title: str = "") -> np.ndarray:
        """As :meth:`Renderer.frame`."""
        from matplotlib.patches import Polygon, Rectangle

        p, t, ax = self.params, self.trailer, self.ax
        ax.clear()
        xl, yl = view_limits(poses, tracks, t, self.width, self.height)
        ax.set_facecolor(_WATER)
        half_w = 0.5 * p.beam + t.clearance
        ax.add_patch(Rectangle((-t.length, yl[0]), t.length + t.shore_x, yl[1] - yl[0], color=_RAMP, zorder=1))
        ax.add_patch(Rectangle((t.shore_x, yl[0]), xl[1] - t.shore_x, yl[1] - yl[0], color=_SHORE, zorder=1))
        ax.add_patch(Rectangle((-t.length, -half_w), t.length, 2 * half_w, color=_WATER, zorder=1.5))
        for outline in guide_on_outlines(p.beam, t):
            ax.add_patch(Polygon(outline, closed=True, color=_RAIL, zorder=3))
        ax.add_patch(Rectangle((-t.zone_length, -t.zone_half_width), t.zone_length, 2 * t.zone_half_width,
                               fill=False, ls="--", ec=_ZONE, lw=1.2, zorder=2))
        ax.plot([0], [0], marker="x", color="red", ms=8, zorder=4)
        for tr in tracks:
            tr = np.asarray(tr, dtype=float).reshape(-1, 2)
            if len(tr) > 1:
                ax.plot(tr[:, 0], tr[:, 1], color="white", lw=1.0, alpha=0.8, zorder=4)
        for x, y, psi in poses:
            ax.add_patch(Polygon(hull_outline(x, y, psi, p), closed=True, fc=_HULL, ec="black", lw=1.0, zorder=5))
        speed, wind_from = wind
        if speed > 0:
            # Arrow in the corner pointing where the wind blows to, length proportional to speed.
            ox, oy = xl[0] + 0.12 * (xl[1] - xl[0]), yl[1] - 0.14 * (yl[1] - yl[0])
            scale = 0.012 * (xl[1] - xl[0]) * min(speed, 15.0)
            ax.annotate("", xy=(ox - scale * math.cos(wind_from), oy - scale * math.sin(wind_from)),
                        xytext=(ox, oy), arrowprops=dict(arrowstyle="-|>", color=_WIND, lw=2), zorder=6)
            ax.text(ox, oy + 0.04 * (yl[1] - yl[0]), f"wind {speed:.1f} m/s", color=_WIND, ha="center",
                    fontsize=8, zorder=6)
        ax.set_xlim(*xl)
        ax.set_ylim(*yl)
        ax.set_xlabel(_XLABEL)
        ax.set_ylabel(_YLABEL)
        ax.set_title(title, fontsize=9)
        self.canvas.draw()
        return np.asarray(self.canvas.buffer_rgba())[:, :, :3].copy()

    def close(self) -> None:
        """Nothing to release (no window)."""
