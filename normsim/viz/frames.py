"""Frames of a grid world, in the manner of the CNIRL paper's Fig. 2 and 3.

A frame shows the reward map of the robot's currently active reward function
(lighter = higher), the grid cells, the robot as a red dot with its trajectory
as a red line, the humans as markers coloured by their status with a small
label, and the goal cells outlined.  A status's colour is the scenario's
(``display: [{status, color}]``, carried by :class:`Human`); a status without
one takes a colour of ``FALLBACK_COLORS`` picked by its name.  Everything here
is a pure function of numpy arrays: nothing knows about worlds or learners.

Coordinates.  A reward map is an array of shape ``[width, height]`` indexed
``[x, y]``; cell ``(x, y)`` is centred on ``(x, y)``.  Two layouts exist:

* ``"vertical"``: x to the right, y up, origin lower-left (a 15 x 15 party).
* ``"horizontal"``: y to the right, x up (a 3 x 40 marathon track lies on its
  side and reads left to right).  Cells across the lanes may be drawn taller
  than they are wide so that markers and labels stay readable; the axis labels
  always say which world coordinate runs along which screen axis.

``orientation="auto"`` (the default) picks ``"horizontal"`` when the grid is at
least twice as tall as it is wide, else ``"vertical"``.

Matplotlib is used through its Agg canvas only (``FigureCanvasAgg``): no pyplot,
so no figure is ever registered globally and none can leak.

Speed: :class:`FrameRenderer` builds its figure once and only updates artists,
so a frame costs about one Agg draw.  The functional :func:`render_frame` keeps
a small cache of renderers keyed by layout, so calling it in a loop is as fast.
"""
from __future__ import annotations

import os
import threading
import zlib
from collections import OrderedDict
from dataclasses import dataclass
from typing import Iterable, NamedTuple, Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Rectangle
from matplotlib.transforms import Bbox, offset_copy

from normsim.files import write_atomic

__all__ = [
    "Human",
    "FALLBACK_COLORS",
    "FrameRenderer",
    "render_frame",
    "save_gif",
    "save_png",
]

# --------------------------------------------------------------------------- #
# Humans and their status colours
# --------------------------------------------------------------------------- #


@dataclass(frozen=True)
class Human:
    """A human on the map: position (cell units, floats allowed), label, status."""

    x: float
    y: float
    label: str
    status: str
    color: str | None = None  # the scenario's for this status (``display:``); None: a fallback colour


#: Colours of statuses a scenario gives none: matplotlib's tab10 without its red (the robot's) and its
#: grey (the background's and the axes' tone).
FALLBACK_COLORS: tuple[str, ...] = ("#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#bcbd22", "#17becf")


def _color(status: str, color: str | None) -> str:
    """The declared colour, else a fallback one by the status's name (the same in every frame and run)."""
    return color or FALLBACK_COLORS[zlib.crc32(status.encode()) % len(FALLBACK_COLORS)]


def _label(status: str) -> str:
    return status.replace("_", " ")


_ROBOT_COLOR = "#e41a1c"
_DPI = 100
_FONT = 8  # points
_SMALL_FONT = 7


# --------------------------------------------------------------------------- #
# Atomic writes
# --------------------------------------------------------------------------- #


def _as_rgb_uint8(image: np.ndarray, what: str = "image") -> np.ndarray:
    a = np.asarray(image)
    if a.dtype != np.uint8:
        raise TypeError(f"{what} must be uint8, got {a.dtype}")
    if a.ndim == 2:
        return a
    if a.ndim != 3 or a.shape[2] not in (3, 4):
        raise ValueError(f"{what} must be (H, W), (H, W, 3) or (H, W, 4), got {a.shape}")
    return a


def save_png(image: np.ndarray, path: str | os.PathLike) -> None:
    """Write a uint8 (H, W[, 3|4]) array as a PNG, atomically."""
    import imageio.v3 as iio

    a = _as_rgb_uint8(image)
    write_atomic(path, lambda tmp: iio.imwrite(tmp, a, extension=".png"))


def save_gif(frames: Sequence[np.ndarray], path: str | os.PathLike, fps: float = 6) -> None:
    """Write equal-shaped uint8 frames as a looping GIF at ``fps``, atomically.

    Note: Pillow's GIF encoder merges *consecutive identical* frames into one
    (adding their durations, so playback timing is unchanged); the file then
    holds fewer frames than were given.
    """
    import imageio.v3 as iio

    if len(frames) == 0:
        raise ValueError("save_gif needs at least one frame")
    if fps <= 0:
        raise ValueError("fps must be positive")
    arrays = [_as_rgb_uint8(f, "frame") for f in frames]
    shape = arrays[0].shape
    for i, f in enumerate(arrays):
        if f.shape != shape:
            raise ValueError(f"frame {i} has shape {f.shape}, frame 0 has {shape}")
    stack = np.stack(arrays)
    if stack.ndim == 4 and stack.shape[3] == 4:
        stack = stack[..., :3]
    duration_ms = 1000.0 / fps
    write_atomic(
        path,
        lambda tmp: iio.imwrite(tmp, stack, extension=".gif", duration=duration_ms, loop=0),
    )


# --------------------------------------------------------------------------- #
# The frame renderer
# --------------------------------------------------------------------------- #


def _tick_step(cell_px: float, min_px: float = 22.0) -> int:
    for step in (1, 2, 5, 10, 20, 50, 100):
        if cell_px * step >= min_px:
            return step
    return 100


def _cells_array(cells: Iterable, what: str) -> np.ndarray:
    a = np.asarray(list(cells) if not isinstance(cells, np.ndarray) else cells, dtype=float)
    if a.size == 0:
        return np.zeros((0, 2))
    a = a.reshape(-1, 2) if a.ndim == 1 and a.size == 2 else a
    if a.ndim != 2 or a.shape[1] != 2:
        raise ValueError(f"{what} must be a sequence of (x, y), got shape {a.shape}")
    return a


class _Box(NamedTuple):
    """A frame's layout in pixels: the figure's size and where the axes sit in it."""
    W: int
    H: int
    bottom: float
    ax_left: float
    axes_w: float
    axes_h: float


class FrameRenderer:
    """Renders frames of one grid layout, reusing one figure.

    Parameters
    ----------
    width, height:
        Grid size in cells (x in ``0..width-1``, y in ``0..height-1``).
    size_px:
        Width of the output image in pixels.  The height follows from the grid's
        aspect, plus room for the title, axis labels and legend.
    orientation:
        ``"auto"``, ``"vertical"`` (x right, y up) or ``"horizontal"`` (y right,
        x up).  See the module docstring.
    colorbar:
        Reserve a colour bar for the reward map at the right.
    legend_statuses:
        Statuses to list in the legend.  ``None``: the statuses present in each
        frame (the legend then follows the frame's content).

    Frames of one renderer all have the same shape, and a frame depends only on
    the arguments of :meth:`render` (never on earlier frames).
    """

    def __init__(
        self,
        width: int,
        height: int,
        size_px: int = 480,
        *,
        orientation: str = "auto",
        colorbar: bool = True,
        legend_statuses: Sequence[str] | None = None,
        entity_label: str = "object",
        cmap: str = "viridis",
    ) -> None:
        width, height, size_px = int(width), int(height), int(size_px)
        if width < 1 or height < 1:
            raise ValueError(f"grid must be at least 1 x 1, got {width} x {height}")
        if size_px < 120:
            raise ValueError("size_px must be at least 120")
        if orientation == "auto":
            orientation = "horizontal" if height >= 2 * width else "vertical"
        if orientation not in ("vertical", "horizontal"):
            raise ValueError(f"orientation must be auto, vertical or horizontal, not {orientation!r}")
        self.width, self.height, self.size_px = width, height, size_px
        self.orientation = orientation
        self.horizontal = orientation == "horizontal"
        self.legend_statuses = None if legend_statuses is None else tuple(legend_statuses)
        self.entity_label = entity_label
        self._has_cbar = bool(colorbar)
        # display grid: columns along the screen x axis, rows along screen y
        self.ncols, self.nrows = (height, width) if self.horizontal else (width, height)
        self._build(cmap)

    # -- layout ------------------------------------------------------------ #
    def _build(self, cmap: str) -> None:
        box = self._layout()
        self._build_axes(box)
        self._build_reward_image(box, cmap)
        self._build_grid_lines()
        self._build_markers()
        self._build_labels_and_caches(box)

    def _layout(self) -> "_Box":
        """Cell and figure sizes in pixels (sets ``out_shape`` and the cell sizes)."""
        W = self.size_px
        left, right = 46, (70 if self._has_cbar else 16)
        top = 26
        legend_h = 34
        bottom = 34 + legend_h
        avail_w = W - left - right
        max_axes_h = 1.6 * W
        # Square cells, except that cells across the short side of a long, thin
        # grid may be stretched (never squeezed) up to 28 px so that markers
        # and labels stay readable.
        if self.ncols >= self.nrows:
            cell_w = avail_w / self.ncols
            cell_h = cell_w
            if 2 * self.nrows <= self.ncols:
                cell_h = max(cell_w, min(28.0, max_axes_h / self.nrows))
        else:
            cell_h = min(avail_w / self.ncols, max_axes_h / self.nrows)
            cell_w = cell_h
            if 2 * self.ncols <= self.nrows:
                cell_w = max(cell_h, min(28.0, avail_w / self.ncols))
        axes_w, axes_h = cell_w * self.ncols, cell_h * self.nrows
        H = int(round(top + axes_h + bottom))
        self.out_shape = (H, W, 3)
        self._cell_px = min(cell_w, cell_h)
        self._cell_w, self._cell_h = cell_w, cell_h
        ax_left = left + (avail_w - axes_w) / 2
        return _Box(W, H, bottom, ax_left, axes_w, axes_h)

    def _build_axes(self, box: "_Box") -> None:
        """The figure, its canvas and the axes with ticks, axis labels and the (animated) title."""
        W, H, bottom, ax_left, axes_w, axes_h = box
        cell_w, cell_h = self._cell_w, self._cell_h
        fig = Figure(figsize=(W / _DPI, H / _DPI), dpi=_DPI, facecolor="white")
        self._canvas = FigureCanvasAgg(fig)
        self.fig = fig
        ax = fig.add_axes((ax_left / W, bottom / H, axes_w / W, axes_h / H))
        self.ax = ax
        ax.set_xlim(-0.5, self.ncols - 0.5)
        ax.set_ylim(-0.5, self.nrows - 0.5)
        ax.set_aspect("auto")
        ax.set_facecolor("#ebebeb")
        sx = _tick_step(cell_w)
        sy = _tick_step(cell_h, 14.0)
        ax.set_xticks(np.arange(0, self.ncols, sx))
        ax.set_yticks(np.arange(0, self.nrows, sy))
        ax.tick_params(labelsize=_SMALL_FONT, length=2, pad=1.5)
        if self.horizontal:
            ax.set_xlabel("y (along the track)", fontsize=_FONT, labelpad=1)
            ax.set_ylabel("x (lane)", fontsize=_FONT, labelpad=2)
        else:
            ax.set_xlabel("x", fontsize=_FONT, labelpad=1)
            ax.set_ylabel("y", fontsize=_FONT, labelpad=2)
        self._title = ax.set_title("", fontsize=_FONT + 1, pad=4)
        self._title.set_animated(True)

    def _build_reward_image(self, box: "_Box", cmap: str) -> None:
        """The reward map's image and, if asked for, its colour bar (cached by limits in ``_draw``)."""
        W, H, bottom, ax_left, axes_w, axes_h = box
        ax, fig = self.ax, self.fig
        self._image = ax.imshow(
            np.zeros((self.nrows, self.ncols)),
            cmap=cmap,
            origin="lower",
            extent=(-0.5, self.ncols - 0.5, -0.5, self.nrows - 0.5),
            interpolation="nearest",
            aspect="auto",
            vmin=0.0,
            vmax=1.0,
            zorder=0,
            animated=True,
        )
        if self._has_cbar:
            cb_left = (ax_left + axes_w + 8) / W
            cax = fig.add_axes((cb_left, bottom / H, 10 / W, axes_h / H))
            self._cbar = fig.colorbar(self._image, cax=cax)
            self._cbar.ax.tick_params(labelsize=_SMALL_FONT, length=2, pad=1.5)
            self._cbar.set_label("reward", fontsize=_SMALL_FONT, labelpad=2)
            self._cax = cax
            cax.set_animated(True)
            # the colour bar strip (bar, ticks, label) in display pixels, for caching
            self._cbar_box = Bbox.from_extents(
                (ax_left + axes_w + 2) / W * W, max(0.0, bottom - 12), W, min(H, bottom + axes_h + 12)
            )
        else:
            self._cbar = None
            self._cax = None

    def _build_grid_lines(self) -> None:
        """White lines at the cell boundaries."""
        segs = [((c - 0.5, -0.5), (c - 0.5, self.nrows - 0.5)) for c in range(1, self.ncols)]
        segs += [((-0.5, r - 0.5), (self.ncols - 0.5, r - 0.5)) for r in range(1, self.nrows)]
        self._grid = LineCollection(segs, colors=[(1, 1, 1, 0.35)], linewidths=0.6, zorder=1,
                                    animated=True)
        self.ax.add_collection(self._grid)

    def _build_markers(self) -> None:
        """Entity stars, the robot's trajectory and dot, one line of markers per human status."""
        ax = self.ax
        # marker sizes from the cell size (points)
        # (geometric mean: on a stretched track, markers may overlap a cell's
        # narrow side a little rather than shrink to dots)
        cell_pt = float(np.sqrt(self._cell_w * self._cell_h)) * 72.0 / _DPI
        self._human_ms = float(np.clip(0.62 * cell_pt, 4.5, 12.0))
        self._robot_ms = float(np.clip(0.55 * cell_pt, 4.0, 10.0))
        self._entity_ms = float(np.clip(0.7 * cell_pt, 5.0, 13.0))

        # goal outlines: a black and a white rectangle per cell, from a pool
        self._goal_patches: list[tuple[Rectangle, Rectangle]] = []
        # entity cells (e.g. supply locations) as black stars
        self._entities = Line2D(
            [], [], linestyle="none", marker="*", markersize=self._entity_ms,
            markerfacecolor="black", markeredgecolor="white", markeredgewidth=0.6, zorder=3, animated=True,
        )
        ax.add_line(self._entities)
        # trajectory and robot
        self._traj = Line2D(
            [], [], color=_ROBOT_COLOR, linewidth=1.8, alpha=0.9, zorder=4,
            solid_capstyle="round", solid_joinstyle="round", animated=True,
        )
        ax.add_line(self._traj)
        self._robot = Line2D(
            [], [], linestyle="none", marker="o", markersize=self._robot_ms,
            markerfacecolor=_ROBOT_COLOR, markeredgecolor="white", markeredgewidth=1.0, zorder=6, animated=True,
        )
        ax.add_line(self._robot)
        # humans: one Line2D per colour (cheap to update), made when a colour is first drawn
        self._human_lines: dict[str, Line2D] = {}
        self._human_order: list[str] = []  # this frame's drawing order of the lines
        self._colors: dict[str, str] = {}  # each status's colour when last drawn (for ``legend_statuses``)

    def _build_labels_and_caches(self, box: "_Box") -> None:
        """Label offsets, the legend's place and the blitting caches."""
        H, bottom = box.H, box.bottom
        ax, fig = self.ax, self.fig
        self._labels: list = []
        r = 0.5 * self._human_ms + 0.5  # points: marker radius plus a gap
        self._label_tf = {
            (ha, va): offset_copy(
                ax.transData, fig=fig, units="points",
                x=(r if ha == "left" else -r) * 0.8, y=(r if va == "bottom" else -r) * 0.8,
            )
            for ha in ("left", "right") for va in ("bottom", "top")
        }
        self._legend = None
        self._legend_key: tuple | None = None
        self._legend_anchor = (0.5, (bottom - 31) / H)  # just below the x label
        self._bg = None  # static background (everything not animated)
        self._cbar_cache: "OrderedDict[tuple[float, float], object]" = OrderedDict()
        for sp in ax.spines.values():  # spines are redrawn over the image
            sp.set_animated(True)

    # -- helpers ----------------------------------------------------------- #
    def _disp(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World (x, y) rows to display (u, v) columns."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        if self.horizontal:
            return xy[:, 1], xy[:, 0]
        return xy[:, 0], xy[:, 1]

    def _set_goals(self, goals: np.ndarray) -> None:
        ax = self.ax
        while len(self._goal_patches) < len(goals):
            outer = Rectangle((0, 0), 1, 1, fill=False, edgecolor="black", linewidth=3.2, zorder=2,
                              animated=True)
            inner = Rectangle((0, 0), 1, 1, fill=False, edgecolor="white", linewidth=1.4, zorder=2.1,
                              animated=True)
            ax.add_patch(outer)
            ax.add_patch(inner)
            self._goal_patches.append((outer, inner))
        u, v = self._disp(goals) if len(goals) else (np.zeros(0), np.zeros(0))
        for i, (outer, inner) in enumerate(self._goal_patches):
            on = i < len(goals)
            for p in (outer, inner):
                p.set_visible(on)
                if on:
                    # inset a little so that neighbouring goal cells stay distinct
                    p.set_xy((u[i] - 0.44, v[i] - 0.44))
                    p.set_width(0.88)
                    p.set_height(0.88)

    def _set_labels(self, humans: Sequence[Human]) -> None:
        ax = self.ax
        while len(self._labels) < len(humans):
            t = ax.text(
                0, 0, "", fontsize=_SMALL_FONT, ha="left", va="bottom", zorder=7,
                bbox=dict(boxstyle="round,pad=0.15", facecolor="white", edgecolor="none", alpha=0.75),
                clip_on=False, animated=True,
            )
            self._labels.append(t)
        for i, t in enumerate(self._labels):
            if i < len(humans) and humans[i].label:
                h = humans[i]
                u, v = self._disp(np.array([h.x, h.y]))
                # keep labels inside the axes: flip to the other side at the edges
                uu, vv = float(u[0]), float(v[0])
                ha = "left" if uu < self.ncols - 1.5 else "right"
                va = "bottom" if vv < self.nrows - 1.2 or self.nrows < 3 else "top"
                t.set_position((uu, vv))
                t.set_transform(self._label_tf[(ha, va)])
                t.set_ha(ha)
                t.set_va(va)
                t.set_text(str(h.label))
                t.set_visible(True)
            else:
                t.set_visible(False)
                t.set_text("")

    def _line(self, color: str) -> Line2D:
        """The marker line of one colour, made on first use."""
        if color not in self._human_lines:
            ln = Line2D([], [], linestyle="none", marker="o", markersize=self._human_ms, markerfacecolor=color,
                        markeredgecolor="black", markeredgewidth=1.1, zorder=5, animated=True)
            self.ax.add_line(ln)
            self._human_lines[color] = ln
        return self._human_lines[color]

    def _legend_entries(self, present: dict[str, set[str]]) -> list[tuple[str, str]]:
        """``(label, colour)`` per colour: statuses sharing a colour share an entry (``runner / unknown``)."""
        if self.legend_statuses is not None:
            groups: dict[str, list[str]] = {}
            for s in self.legend_statuses:
                groups.setdefault(self._colors.get(s) or _color(s, None), []).append(s)
            named = [(names, color) for color, names in groups.items()]
        else:
            named = sorted((sorted(names), color) for color, names in present.items())
        return [(" / ".join(_label(s) for s in names), color) for names, color in named]

    def _set_legend(self, present: dict[str, set[str]], has_goal: bool, has_entities: bool) -> None:
        entries = self._legend_entries(present)
        key = (tuple(entries), has_goal, has_entities)
        if key == self._legend_key:
            return
        if self._legend is not None:
            self._legend.remove()
        handles = [
            Line2D([], [], color=_ROBOT_COLOR, linewidth=1.8, marker="o", markersize=6,
                   markerfacecolor=_ROBOT_COLOR, markeredgecolor="white", label="robot"),
        ]
        if has_goal:
            handles.append(Patch(facecolor="none", edgecolor="black", linewidth=1.6, label="goal"))
        if has_entities:
            handles.append(Line2D([], [], linestyle="none", marker="*", markersize=8,
                                  markerfacecolor="black", markeredgecolor="white",
                                  label=self.entity_label))
        for lab, color in entries:
            handles.append(Line2D([], [], linestyle="none", marker="o", markersize=6.5,
                                  markerfacecolor=color, markeredgecolor="black",
                                  markeredgewidth=1.0, label=lab))
        n = len(handles)
        ncol = n if n <= (5 if self.size_px < 600 else 8) else (n + 1) // 2
        self._legend = self.fig.legend(
            handles=handles, loc="upper center", bbox_to_anchor=self._legend_anchor,
            ncol=ncol, fontsize=_SMALL_FONT, frameon=False, handlelength=1.6,
            columnspacing=1.0, handletextpad=0.4, borderaxespad=0.0, labelspacing=0.3,
        )
        self._legend_key = key
        self._bg = None  # the static background changed

    def _draw(self) -> None:
        """Blit: restore the static background, then draw the animated artists."""
        canvas = self._canvas
        if self._bg is None:
            image_on = self._image.get_visible()
            self._image.set_visible(False)
            canvas.draw()
            self._image.set_visible(image_on)
            self._bg = canvas.copy_from_bbox(self.fig.bbox)
        canvas.restore_region(self._bg)
        renderer = canvas.get_renderer()
        if self._cax is not None and self._cax.get_visible():
            key = tuple(float(c) for c in self._image.get_clim())
            region = self._cbar_cache.get(key)
            if region is None:
                self._cax.draw(renderer)
                region = canvas.copy_from_bbox(self._cbar_box)
                self._cbar_cache[key] = region
                while len(self._cbar_cache) > 32:
                    self._cbar_cache.popitem(last=False)
            else:
                canvas.restore_region(region)
        ax = self.ax
        artists = [self._image, self._grid, self._entities, self._traj, self._robot]
        artists += [p for pair in self._goal_patches for p in pair]
        artists += [self._human_lines[c] for c in self._human_order] + self._labels
        artists += list(ax.spines.values())
        for a in sorted(artists, key=lambda a: a.get_zorder()):
            if a.get_visible():
                a.draw(renderer)
        if self._title.get_text():
            self._title.draw(renderer)

    # -- public ------------------------------------------------------------ #
    def render(
        self,
        reward_map: np.ndarray | None,
        robot: Sequence[float] | None,
        trajectory: np.ndarray | None,
        humans: Sequence[Human],
        goal_cells: Iterable = (),
        title: str = "",
        *,
        entity_cells: Iterable = (),
    ) -> np.ndarray:
        """Draw one frame and return it as an (H, W, 3) uint8 array (a copy)."""
        self._show_reward_map(reward_map)
        goals = _cells_array(goal_cells, "goal_cells")
        self._set_goals(goals)
        ents = _cells_array(entity_cells, "entity_cells")
        if len(ents):
            self._entities.set_data(*self._disp(ents))
        else:
            self._entities.set_data([], [])
        self._show_robot(robot, trajectory)
        humans = list(humans)
        present = self._show_humans(humans)
        self._set_labels(humans)
        self._set_legend(present, len(goals) > 0, len(ents) > 0)
        self._title.set_text(title)
        self._draw()
        return self._frame()

    def _show_reward_map(self, reward_map: np.ndarray | None) -> None:
        """The map on its own colour limits (a flat map padded), or a grey background for ``None``."""
        if reward_map is not None:
            m = np.asarray(reward_map, dtype=float)
            if m.shape != (self.width, self.height):
                raise ValueError(
                    f"reward_map must have shape (width, height) = {(self.width, self.height)}, got {m.shape}"
                )
            finite = m[np.isfinite(m)]
        else:
            m, finite = None, np.zeros(0)
        if m is not None and finite.size:
            lo, hi = float(finite.min()), float(finite.max())
            if hi - lo < 1e-12:
                pad = max(abs(lo) * 0.05, 0.5)
                lo, hi = lo - pad, hi + pad
            data = m if self.horizontal else m.T
            self._image.set_data(np.ma.masked_invalid(data))
            self._image.set_clim(lo, hi)
            self._image.set_visible(True)
            self._grid.set_color([(1, 1, 1, 0.35)])
            if self._cax is not None:
                self._cax.set_visible(True)
        else:
            self._image.set_visible(False)
            self._grid.set_color([(0, 0, 0, 0.15)])
            if self._cax is not None:
                self._cax.set_visible(False)

    def _show_robot(self, robot: Sequence[float] | None, trajectory: np.ndarray | None) -> None:
        """The robot's dot and the red line of its trajectory (either may be absent)."""
        if trajectory is not None and np.size(trajectory):
            tr = np.asarray(trajectory, dtype=float)
            if tr.ndim != 2 or tr.shape[1] != 2:
                raise ValueError(f"trajectory must have shape [T, 2], got {tr.shape}")
            self._traj.set_data(*self._disp(tr))
        else:
            self._traj.set_data([], [])
        if robot is not None:
            self._robot.set_data(*self._disp(np.asarray(robot, dtype=float)))
        else:
            self._robot.set_data([], [])

    def _show_humans(self, humans: list[Human]) -> dict[str, set[str]]:
        """Each human on its colour's line of markers, a later human's colour drawn over an earlier one's
        (the runner over its break location); the statuses present per colour."""
        points: dict[str, list[tuple[float, float]]] = {}
        present: dict[str, set[str]] = {}
        last: dict[str, int] = {}
        for i, h in enumerate(humans):
            color = _color(h.status, h.color)
            points.setdefault(color, []).append((float(h.x), float(h.y)))
            present.setdefault(color, set()).add(h.status)
            last[color] = i
            self._colors[h.status] = color
        for color in points:
            self._line(color)
        for color, ln in self._human_lines.items():
            if color in points:
                ln.set_data(*self._disp(np.array(points[color])))
            else:
                ln.set_data([], [])
        self._human_order = sorted(points, key=last.__getitem__)
        return present

    def _frame(self) -> np.ndarray:
        """The canvas as an (H, W, 3) uint8 copy of ``out_shape``."""
        buf = np.asarray(self._canvas.buffer_rgba())
        out = buf[..., :3]
        H, W, _ = self.out_shape
        if out.shape[:2] != (H, W):  # guard against off-by-one canvas rounding
            fixed = np.full((H, W, 3), 255, dtype=np.uint8)
            h, w = min(H, out.shape[0]), min(W, out.shape[1])
            fixed[:h, :w] = out[:h, :w]
            return fixed
        return np.ascontiguousarray(out)

    def close(self) -> None:
        """Release the figure (the renderer is unusable afterwards)."""
        self.fig.clear()
        self._labels = []
        self._goal_patches = []

    def __enter__(self) -> "FrameRenderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# A few renderers reused by render_frame, keyed by layout.
_CACHE: "OrderedDict[tuple, FrameRenderer]" = OrderedDict()
_CACHE_SIZE = 4
_CACHE_LOCK = threading.Lock()


def render_frame(
    width: int,
    height: int,
    reward_map: np.ndarray | None,
    robot: Sequence[float] | None,
    trajectory: np.ndarray | None,
    humans: Sequence[Human],
    goal_cells: Iterable,
    title: str = "",
    size_px: int = 480,
    *,
    entity_cells: Iterable = (),
    orientation: str = "auto",
    colorbar: bool = True,
) -> np.ndarray:
    """Render one frame as an (H, W, 3) uint8 array; see :class:`FrameRenderer`.

    ``reward_map`` is ``[width, height]`` indexed ``[x, y]`` (or ``None``: a grey
    background), ``robot`` is ``(x, y)``, ``trajectory`` ``[T, 2]`` of ``(x, y)``,
    ``goal_cells`` and ``entity_cells`` sequences of ``(x, y)``.  Renderers are
    cached per layout, so this is cheap to call in a loop; equal inputs give
    equal arrays.
    """
    key = (int(width), int(height), int(size_px), orientation, bool(colorbar))
    with _CACHE_LOCK:
        r = _CACHE.pop(key, None)
        if r is None:
            r = FrameRenderer(width, height, size_px, orientation=orientation, colorbar=colorbar)
        _CACHE[key] = r
        while len(_CACHE) > _CACHE_SIZE:
            _, old = _CACHE.popitem(last=False)
            old.close()
        return r.render(
            reward_map, robot, trajectory, humans, goal_cells, title, entity_cells=entity_cells
        )
