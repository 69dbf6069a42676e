"""Top-down rendering of the trailer site: shore, ramp, trailer, loading zone, boats, tracks and wind.

Headless (matplotlib's Agg canvas); ``"human"`` mode shows the same frames in a pygame window.
Coordinates are the trailer frame (DESIGN.md section 2), drawn with x to the right and y up.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from .params import BoatParams
from .trailer import TrailerParams, guide_on_outlines

__all__ = ["Renderer", "hull_outline"]


def hull_outline(x: float, y: float, psi: float, p: BoatParams) -> np.ndarray:
    """Hull outline (pontoon: a rectangle with a tapered bow), closed polygon (k, 2) in the trailer frame."""
    stern = p.bow_offset - p.loa
    hb = 0.5 * p.beam
    taper = p.bow_offset - 0.12 * p.loa
    body = np.array([[stern, hb], [taper, hb], [p.bow_offset, 0.5 * hb], [p.bow_offset, -0.5 * hb],
                     [taper, -hb], [stern, -hb], [stern, hb]])
    c, s = math.cos(psi), math.sin(psi)
    return np.column_stack([x + c * body[:, 0] - s * body[:, 1], y + s * body[:, 0] + c * body[:, 1]])


class Renderer:
    """Draws frames of size ``width`` x ``height`` pixels (RGB uint8)."""

    def __init__(self, params: BoatParams, trailer: TrailerParams, width: int = 640, height: int = 480) -> None:
        # Its own Agg canvas: no pyplot, and the process's matplotlib backend is left alone.
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self.params, self.trailer = params, trailer
        self.width, self.height = width, height
        self.figure = Figure(figsize=(width / 100, height / 100), dpi=100)
        self.canvas = FigureCanvasAgg(self.figure)
        self.ax = self.figure.add_axes((0.1, 0.1, 0.87, 0.84))
        self._window = None
        self._clock = None

    def frame(self, poses: Sequence[Sequence[float]], tracks: Sequence[np.ndarray], wind: tuple[float, float],
              title: str = "") -> np.ndarray:
        """An RGB frame of the boats at ``poses`` [(x, y, psi)], their ``tracks`` [(k, 2) arrays of CG
        positions] and the true ``wind`` (speed m/s, from rad)."""
        from matplotlib.patches import Polygon, Rectangle

        p, t, ax = self.params, self.trailer, self.ax
        ax.clear()
        pts = [np.asarray(tr, dtype=float).reshape(-1, 2) for tr in tracks if len(tr)]
        pts.append(np.array([[x, y] for x, y, _ in poses]).reshape(-1, 2))
        pts.append(np.array([[-t.zone_length - 5.0, -10.0], [t.shore_x + 8.0, 10.0]]))
        allpts = np.concatenate(pts)
        lo, hi = allpts.min(axis=0) - 8.0, allpts.max(axis=0) + 8.0
        hi[0] = max(hi[0], t.shore_x + 8.0)
        # Keep the aspect ratio of the canvas so that metres are square.
        span = max((hi[0] - lo[0]) / self.width, (hi[1] - lo[1]) / self.height)
        cx, cy = (lo + hi) / 2
        xl = (cx - span * self.width / 2, cx + span * self.width / 2)
        yl = (cy - span * self.height / 2, cy + span * self.height / 2)
        ax.set_facecolor("#3d7ab8")  # water
        half_w = 0.5 * p.beam + t.clearance
        ax.add_patch(Rectangle((-t.length, yl[0]), t.length + t.shore_x, yl[1] - yl[0], color="#9fb4c2", zorder=1))
        ax.add_patch(Rectangle((t.shore_x, yl[0]), xl[1] - t.shore_x, yl[1] - yl[0], color="#c8b27d", zorder=1))
        ax.add_patch(Rectangle((-t.length, -half_w), t.length, 2 * half_w, color="#3d7ab8", zorder=1.5))
        for outline in guide_on_outlines(p.beam, t):
            ax.add_patch(Polygon(outline, closed=True, color="#222222", zorder=3))
        ax.add_patch(Rectangle((-t.zone_length, -t.zone_half_width), t.zone_length, 2 * t.zone_half_width,
                               fill=False, ls="--", ec="#ffd24d", lw=1.2, zorder=2))
        ax.plot([0], [0], marker="x", color="red", ms=8, zorder=4)
        for tr in tracks:
            tr = np.asarray(tr, dtype=float).reshape(-1, 2)
            if len(tr) > 1:
                ax.plot(tr[:, 0], tr[:, 1], color="white", lw=1.0, alpha=0.8, zorder=4)
        for x, y, psi in poses:
            ax.add_patch(Polygon(hull_outline(x, y, psi, p), closed=True, fc="#f2f2f2", ec="black", lw=1.0,
                                 zorder=5))
        speed, wind_from = wind
        if speed > 0:
            # Arrow in the corner pointing where the wind blows to, length proportional to speed.
            ox, oy = xl[0] + 0.12 * (xl[1] - xl[0]), yl[1] - 0.14 * (yl[1] - yl[0])
            scale = 0.012 * (xl[1] - xl[0]) * min(speed, 15.0)
            ax.annotate("", xy=(ox - scale * math.cos(wind_from), oy - scale * math.sin(wind_from)),
                        xytext=(ox, oy), arrowprops=dict(arrowstyle="-|>", color="#7b2cbf", lw=2), zorder=6)
            ax.text(ox, oy + 0.04 * (yl[1] - yl[0]), f"wind {speed:.1f} m/s", color="#7b2cbf", ha="center",
                    fontsize=8, zorder=6)
        ax.set_xlim(*xl)
        ax.set_ylim(*yl)
        ax.set_xlabel("x [m] (trailer frame, up the ramp)")
        ax.set_ylabel("y [m]")
        ax.set_title(title, fontsize=9)
        self.canvas.draw()
        return np.asarray(self.canvas.buffer_rgba())[:, :, :3].copy()

    def show(self, frame: np.ndarray, fps: float) -> None:
        """Show a frame in a pygame window (``render_mode="human"``)."""
        try:
            import pygame
        except ImportError as exc:  # pragma: no cover - depends on the install
            from gymnasium.error import DependencyNotInstalled

            raise DependencyNotInstalled('render_mode="human" needs pygame: pip install "atls-gym[human]"') from exc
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
