"""Static figures: reward maps, training curves, activations, series, scaling.

Every function takes plain numbers / numpy arrays, draws on a matplotlib
``Figure`` with an Agg canvas (no pyplot, so nothing is registered globally and
no figure can leak), and writes its file atomically (a temp file in the same
folder, then ``os.replace``).  The file format follows the path's suffix
(``.png`` usually; ``.pdf`` / ``.svg`` work too).
"""
from __future__ import annotations

import math
import os
from typing import Iterable, Mapping, Sequence

import matplotlib as mpl
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.image import AxesImage
from matplotlib.lines import Line2D
from matplotlib.patches import Rectangle
from matplotlib.ticker import MaxNLocator
from matplotlib.transforms import blended_transform_factory

from normsim.files import write_atomic

__all__ = [
    "plot_reward_maps",
    "plot_training_curve",
    "plot_activation",
    "plot_series",
    "plot_scaling",
]

DPI = 110
KIND_MARKERS = ("*", "o", "s", "^", "D", "P", "X")  # one per entity kind in a reward map's legend, in declaration order

_STYLE = {
    "font.size": 9,
    "axes.titlesize": 10,
    "axes.labelsize": 9,
    "legend.fontsize": 8,
    "xtick.labelsize": 8,
    "ytick.labelsize": 8,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "grid.linewidth": 0.6,
    "lines.linewidth": 1.6,
    "figure.facecolor": "white",
    "savefig.facecolor": "white",
    "image.cmap": "viridis",
    "svg.hashsalt": "normsim",  # deterministic SVG ids
}


def _figure(w_in: float, h_in: float) -> Figure:
    fig = Figure(figsize=(w_in, h_in), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: str | os.PathLike, *, tight: bool = True) -> None:
    ext = os.path.splitext(os.fspath(path))[1].lstrip(".").lower() or "png"
    metadata = {"Software": None} if ext == "png" else None

    def write(tmp: str) -> None:
        fig.savefig(
            tmp, format=ext, dpi=DPI, bbox_inches="tight" if tight else None,
            pad_inches=0.08, metadata=metadata,
        )

    try:
        write_atomic(path, write)
    finally:
        fig.clear()


def _cells(cells: Iterable, what: str) -> np.ndarray:
    a = np.asarray(cells if isinstance(cells, np.ndarray) else list(cells), dtype=float)
    if a.size == 0:
        return np.zeros((0, 2))
    if a.ndim == 1 and a.size == 2:
        a = a.reshape(1, 2)
    if a.ndim != 2 or a.shape[1] != 2:
        raise ValueError(f"{what} must be a sequence of (x, y), got shape {a.shape}")
    return a


def _tick_step(n: int, target: int = 8) -> int:
    for step in (1, 2, 5, 10, 20, 50, 100):
        if n / step <= target:
            return step
    return 200


# --------------------------------------------------------------------------- #
# Reward maps
# --------------------------------------------------------------------------- #


def plot_reward_maps(
    maps: np.ndarray,
    names: Sequence[str],
    path: str | os.PathLike,
    goal_cells: Iterable = (),
    entity_cells: Iterable | Mapping[str, Iterable] = (),
    *,
    shared_colorbar: bool = False,
    orientation: str = "auto",
    suptitle: str = "",
) -> list[str]:
    """A grid of heat maps, one per reward function ``maps[k]`` (``[width, height]``, ``[x, y]``).

    Square-ish maps are laid out in a near-square grid, x right and y up; tall
    thin maps (height >= 2 x width, e.g. a 3 x 40 track) lie on their side
    (y right, x up) one per row, as in :mod:`normsim.viz.frames`.  Each panel
    has its own colour bar unless ``shared_colorbar`` (reward scales of
    different functions usually differ).  Goal cells are outlined, entity cells
    marked: ``entity_cells`` a mapping ``{kind: cells}`` gives each kind its own
    marker (``KIND_MARKERS``, in order) and a legend entry; plain cells are all stars.
    Returns the legend's entries (none for plain cells).
    """
    maps, names = _checked_maps(maps, names)
    K, width, height = maps.shape
    if orientation == "auto":
        orientation = "horizontal" if height >= 2 * width else "vertical"
    horizontal = orientation == "horizontal"
    ncols_d, nrows_d = (height, width) if horizontal else (width, height)
    goals = _cells(goal_cells, "goal_cells")
    by_kind = dict(entity_cells) if isinstance(entity_cells, Mapping) else {"": entity_cells}
    kinds = [(kind, _cells(cells, "entity_cells"), KIND_MARKERS[i % len(KIND_MARKERS)] if kind else "*")
             for i, (kind, cells) in enumerate(by_kind.items())]
    cols, rows, panel_w, panel_h = _panel_grid(K, horizontal, ncols_d, nrows_d)
    shared = _limits(maps)

    with mpl.rc_context(_STYLE):
        fig = _figure(panel_w * cols + (0.6 if shared_colorbar else 0.0), panel_h * rows + (0.4 if suptitle else 0))
        axes = fig.subplots(rows, cols, squeeze=False)
        images = []
        for k in range(rows * cols):
            ax = axes[k // cols][k % cols]
            if k >= K:
                ax.set_visible(False)
                continue
            lo, hi = shared if shared_colorbar else _limits(maps[k])
            im = _map_panel(ax, maps[k], lo, hi, horizontal, goals, kinds)
            images.append(im)
            ax.set_title(str(names[k]), fontsize=9, pad=3)
            _panel_axis_labels(ax, k, cols, rows, K, horizontal)
            if not shared_colorbar:
                cb = fig.colorbar(im, ax=ax, fraction=0.046 if not horizontal else 0.025, pad=0.02)
                cb.ax.tick_params(labelsize=7, length=2)
        if suptitle:
            fig.suptitle(suptitle, fontsize=11)
        if shared_colorbar:
            cb = fig.colorbar(images[0], ax=axes.ravel().tolist(), fraction=0.03, pad=0.02)
            cb.set_label("reward")
            cb.ax.tick_params(labelsize=7)
        legend = _kinds_legend(fig, kinds, len(goals) > 0)
        _save(fig, path)
        return legend


def _checked_maps(maps: np.ndarray, names: Sequence[str]) -> tuple[np.ndarray, list[str]]:
    """``maps`` as ``[K, width, height]`` floats (one 2-D map: K = 1) with one name each, or ValueError."""
    maps = np.asarray(maps, dtype=float)
    if maps.ndim == 2:
        maps = maps[None]
    if maps.ndim != 3:
        raise ValueError(f"maps must be [K, width, height], got shape {maps.shape}")
    K = maps.shape[0]
    names = list(names)
    if len(names) != K:
        raise ValueError(f"{K} maps but {len(names)} names")
    if K == 0:
        raise ValueError("no maps to plot")
    return maps, names


def _panel_grid(K: int, horizontal: bool, ncols_d: int, nrows_d: int) -> tuple[int, int, float, float]:
    """Columns, rows and one panel's width and height (inches): a track one per row, else near square."""
    if horizontal:
        panel_w = min(9.0, max(4.5, 0.18 * ncols_d))
        return 1, K, panel_w, max(0.9, panel_w * nrows_d / ncols_d * 1.6) + 0.55
    cols = int(math.ceil(math.sqrt(K)))
    return cols, int(math.ceil(K / cols)), 3.3, 2.55 * nrows_d / ncols_d + 0.5


def _limits(values: np.ndarray) -> tuple[float, float]:
    """Colour limits: the finite values' range, widened by 0.5 each way when flat; (0, 1) when none is finite."""
    finite = values[np.isfinite(values)]
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    if hi - lo < 1e-12:
        lo, hi = lo - 0.5, hi + 0.5
    return lo, hi


def _map_panel(ax, m: np.ndarray, lo: float, hi: float, horizontal: bool, goals: np.ndarray, kinds: list) -> AxesImage:
    """One reward map on ``ax``: the image, cell boundaries, ticks, goal outlines and entity markers."""
    ncols_d, nrows_d = (m.shape[1], m.shape[0]) if horizontal else m.shape
    data = m if horizontal else m.T
    im = ax.imshow(
        np.ma.masked_invalid(data), origin="lower", interpolation="nearest",
        extent=(-0.5, ncols_d - 0.5, -0.5, nrows_d - 0.5), vmin=lo, vmax=hi,
        aspect="auto" if horizontal else "equal",
    )
    ax.grid(False)
    for sp in ax.spines.values():
        sp.set_visible(True)
    # cell boundaries
    segs = [((c - 0.5, -0.5), (c - 0.5, nrows_d - 0.5)) for c in range(1, ncols_d)]
    segs += [((-0.5, r - 0.5), (ncols_d - 0.5, r - 0.5)) for r in range(1, nrows_d)]
    ax.add_collection(LineCollection(segs, colors=[(1, 1, 1, 0.25)], linewidths=0.5, zorder=1))
    ax.set_xlim(-0.5, ncols_d - 0.5)
    ax.set_ylim(-0.5, nrows_d - 0.5)
    ax.set_xticks(np.arange(0, ncols_d, _tick_step(ncols_d)))
    ax.set_yticks(np.arange(0, nrows_d, _tick_step(nrows_d, 5 if horizontal else 8)))
    ax.tick_params(which="major", length=2, labelsize=7)
    for gx, gy in goals:
        u, v = (gy, gx) if horizontal else (gx, gy)
        ax.add_patch(Rectangle((u - 0.45, v - 0.45), 0.9, 0.9, fill=False,
                               edgecolor="black", linewidth=2.4, zorder=3))
        ax.add_patch(Rectangle((u - 0.45, v - 0.45), 0.9, 0.9, fill=False,
                               edgecolor="white", linewidth=1.0, zorder=3.1))
    for kind, ents, marker in kinds:
        if len(ents):
            u, v = (ents[:, 1], ents[:, 0]) if horizontal else (ents[:, 0], ents[:, 1])
            ax.plot(u, v, linestyle="none", marker=marker, markersize=8 if marker == "*" else 6,
                    markerfacecolor="black", markeredgecolor="white", markeredgewidth=0.6, zorder=4)
    return im


def _panel_axis_labels(ax, k: int, cols: int, rows: int, K: int, horizontal: bool) -> None:
    """Axis labels on the outer panels only (x under the last row, y on the first column)."""
    last_row = (k // cols == rows - 1) or (k + cols >= K)
    if horizontal:
        if last_row:
            ax.set_xlabel("y (along the track)", fontsize=8)
        ax.set_ylabel("x (lane)", fontsize=8)
    else:
        if last_row:
            ax.set_xlabel("x", fontsize=8)
        if k % cols == 0:
            ax.set_ylabel("y", fontsize=8)


def _kinds_legend(fig: Figure, kinds: list, has_goal: bool) -> list[str]:
    """A legend of the named entity kinds present (and the goal), under the panels; its entries."""
    legend = [(kind, marker) for kind, ents, marker in kinds if kind and len(ents)]
    if not legend:
        return []
    handles = [Line2D([], [], linestyle="none", marker=m, markersize=7, markerfacecolor="black",
                      markeredgecolor="white", label=kind) for kind, m in legend]
    if has_goal:
        handles.append(Line2D([], [], linestyle="none", marker="s", markersize=8, markerfacecolor="none",
                              markeredgecolor="black", markeredgewidth=2, label="goal"))
    fig.legend(handles=handles, loc="outside lower center", ncols=len(handles), frameon=False)
    return [h.get_label() for h in handles]


# --------------------------------------------------------------------------- #
# Training curve
# --------------------------------------------------------------------------- #

_RATE_ORDER = ("help_rate", "avoid_failure_rate")
_RATE_COLORS = {"help_rate": "C0", "avoid_failure_rate": "C3"}


def _num(v) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return float("nan")
    return f


def _rate_label(key: str) -> str:
    return key.replace("_rate", " rate").replace("avoid_failure", "avoid-failure").replace("_", " ")


def plot_training_curve(history: Sequence[Mapping], path: str | os.PathLike, *, title: str = "") -> None:
    """Log-likelihood and evaluation rates over training iterations.

    ``history`` rows look like ``{"iteration": 10, "log_likelihood": -1.2,
    "help_rate": 0.9, "avoid_failure_rate": 0.1, "expert_help_rate": 0.95,
    "expert_avoid_failure_rate": 0.0}``; any key may be missing from a row (rates
    usually only on evaluation rows).  Learned rates are solid with markers, the
    expert's (``expert_<key>``) dashed in the same colour.  Any other key ending
    in ``_rate`` is plotted too.  A row without ``iteration`` takes its index.
    """
    rows = list(history)
    its = np.array([_num(r.get("iteration", i)) for i, r in enumerate(rows)], dtype=float)
    keys: set[str] = set()
    for r in rows:
        keys.update(k for k in r if k.endswith("_rate"))
    learned = {k for k in keys if not k.startswith("expert_")}
    learned |= {k[len("expert_"):] for k in keys if k.startswith("expert_")}
    order = [k for k in _RATE_ORDER if k in learned] + sorted(learned - set(_RATE_ORDER))

    def column(key: str) -> tuple[np.ndarray, np.ndarray]:
        vals = np.array([_num(r.get(key)) for r in rows], dtype=float)
        ok = np.isfinite(vals) & np.isfinite(its)
        idx = np.argsort(its[ok], kind="stable")
        return its[ok][idx], vals[ok][idx]

    with mpl.rc_context(_STYLE):
        fig = _figure(9.0, 3.4)
        ax_ll, ax_r = fig.subplots(1, 2)
        x, y = column("log_likelihood")
        if len(x):
            ax_ll.plot(x, y, color="C2", marker="." if len(x) <= 60 else None, label="log-likelihood")
        else:
            ax_ll.text(0.5, 0.5, "no log-likelihood rows", transform=ax_ll.transAxes,
                       ha="center", va="center", color="0.4")
        ax_ll.set_xlabel("iteration")
        ax_ll.set_ylabel("log-likelihood (per step)" if len(x) else "log-likelihood")
        ax_ll.set_title("training log-likelihood")

        top = 1.0
        plotted = False
        for i, key in enumerate(order):
            color = _RATE_COLORS.get(key, f"C{(i + 4) % 10}")
            x, y = column(key)
            if len(x):
                ax_r.plot(x, y, color=color, marker="o", markersize=3.5, label=f"learned {_rate_label(key)}")
                top = max(top, float(np.max(y)))
                plotted = True
            xe, ye = column("expert_" + key)
            if len(xe):
                if len(xe) == 1:  # a single expert level: a horizontal line
                    ax_r.axhline(ye[0], color=color, linestyle="--", linewidth=1.3,
                                 label=f"expert {_rate_label(key)}")
                else:
                    ax_r.plot(xe, ye, color=color, linestyle="--", linewidth=1.3,
                              label=f"expert {_rate_label(key)}")
                top = max(top, float(np.max(ye)))
                plotted = True
        if plotted:
            ax_r.set_ylim(-0.03, top * 1.03 + 0.02)
            ax_r.legend(loc="best", frameon=False)
        else:
            ax_r.text(0.5, 0.5, "no evaluation rows", transform=ax_r.transAxes,
                      ha="center", va="center", color="0.4")
        ax_r.set_xlabel("iteration")
        ax_r.set_ylabel("rate")
        ax_r.set_title("evaluation: learned (solid) vs expert (dashed)")
        if title:
            fig.suptitle(title, fontsize=11)
        _save(fig, path)


# --------------------------------------------------------------------------- #
# Activation along an episode
# --------------------------------------------------------------------------- #


def plot_activation(
    activations: np.ndarray, names: Sequence[str], path: str | os.PathLike, title: str = ""
) -> None:
    """Stacked areas of the activation weights ``activations[t, k]`` along an episode.

    Weight ``t`` applies during step ``t``, so areas are drawn as steps from
    ``t`` to ``t + 1``.
    """
    a = np.asarray(activations, dtype=float)
    if a.ndim != 2:
        raise ValueError(f"activations must be [T, K], got shape {a.shape}")
    T, K = a.shape
    names = list(names)
    if len(names) != K:
        raise ValueError(f"{K} activation columns but {len(names)} names")
    if T == 0 or K == 0:
        raise ValueError("activations are empty")
    a = np.nan_to_num(a, nan=0.0)
    cmap = mpl.colormaps["tab10" if K <= 10 else "tab20"]
    colors = [cmap(k % cmap.N) for k in range(K)]
    x = np.arange(T + 1)
    ys = np.vstack([a, a[-1:]]).T  # [K, T+1]
    with mpl.rc_context(_STYLE):
        fig = _figure(7.5 if K <= 8 else 8.5, 3.2)
        ax = fig.subplots()
        ax.stackplot(x, ys, labels=names, colors=colors, step="post", alpha=0.9, linewidth=0.0)
        ax.set_xlim(0, T)
        top = float(np.max(a.sum(axis=1)))
        ax.set_ylim(0, max(1.0, top) * 1.02)
        ax.set_xlabel("step")
        ax.set_ylabel("activation weight")
        ax.set_title(title or "activation of the reward functions")
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False,
                  ncol=1 if K <= 12 else 2)
        _save(fig, path)


# --------------------------------------------------------------------------- #
# General series (Fig. 4, 5, 7)
# --------------------------------------------------------------------------- #


def _split_series(value, n: int) -> tuple[np.ndarray, np.ndarray | None]:
    if isinstance(value, (tuple, list)) and len(value) == 2 and np.ndim(value[0]) >= 1:
        y, err = value
    else:
        y, err = value, None
    y = np.asarray(y, dtype=float).ravel()
    if y.shape[0] != n:
        raise ValueError(f"series of length {y.shape[0]} for {n} x values")
    if err is not None:
        err = np.asarray(err, dtype=float)
        if err.ndim == 2 and err.shape == (2, n):
            pass
        else:
            err = err.ravel()
            if err.shape[0] != n:
                raise ValueError(f"error bars of length {err.shape[0]} for {n} x values")
    return y, err


def plot_series(
    x,
    series: Mapping[str, object],
    path: str | os.PathLike,
    xlabel: str,
    ylabel: str,
    title: str,
    reference: Mapping[str, float] | None = None,
    logy: bool = False,
    dashed: Sequence[str] = (),
) -> None:
    """Curves over a shared ``x``, with optional error bands and reference levels.

    ``series`` maps a name to ``(y, yerr)``; ``yerr`` may be ``None``, an array
    of half-widths, or a ``[2, n]`` array of (lower, upper) half-widths, drawn as
    a shaded band.  A bare ``y`` array is accepted too.  ``reference`` maps a
    name to a level drawn as a dashed horizontal line (e.g. the expert); a
    reference named like a series takes that series' colour.  With ``logy``,
    non-positive values are left out. Series named in ``dashed`` (a reference that varies
    with ``x``, like the expert across sizes) are drawn dashed in grey, under the others.
    """
    x = np.asarray(x, dtype=float).ravel()
    n = x.shape[0]
    with mpl.rc_context(_STYLE):
        fig = _figure(6.0, 3.8)
        ax = fig.subplots()
        colors: dict[str, str] = {}
        for i, (name, value) in enumerate(series.items()):
            y, err = _split_series(value, n)
            color = "0.35" if name in dashed else f"C{i % 10}"
            colors[name] = color
            yp = np.where(y > 0, y, np.nan) if logy else y
            ax.plot(x, yp, color=color, marker="o" if n <= 40 else None, markersize=3.5, label=str(name),
                    linestyle="--" if name in dashed else "-", zorder=1 if name in dashed else 2)
            if err is not None:
                lo_e, hi_e = (err[0], err[1]) if err.ndim == 2 else (err, err)
                lo, hi = y - lo_e, y + hi_e
                if logy:
                    tiny = np.nanmin(yp[yp > 0]) * 0.1 if np.any(yp > 0) else 1e-12
                    lo = np.where(np.isfinite(yp), np.maximum(lo, tiny), np.nan)
                    hi = np.where(np.isfinite(yp), hi, np.nan)
                ax.fill_between(x, lo, hi, color=color, alpha=0.18, linewidth=0)
        styles = ["--", ":", "-.", (0, (5, 2, 1, 2))]
        for j, (name, level) in enumerate((reference or {}).items()):
            level = float(level)
            if logy and level <= 0:
                continue
            color = colors.get(name, "0.25")
            ax.axhline(level, color=color, linestyle=styles[j % len(styles)], linewidth=1.3,
                       label=f"{name} (reference)" if name in colors else str(name))
        if logy:
            ax.set_yscale("log")
        if n and np.all(x == np.round(x)):
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        if series or reference:
            ax.legend(loc="best", frameon=False)
        _save(fig, path)


# --------------------------------------------------------------------------- #
# Scaling (Fig. 6)
# --------------------------------------------------------------------------- #


def plot_scaling(
    results: Mapping[str, Sequence[Mapping]], path: str | os.PathLike, title: str
) -> None:
    """Seconds per training iteration against the number of objects (Fig. 6).

    ``results[learner]`` is a list of ``{"objects": n, "seconds": s or None,
    "stopped": reason or None}``.  Two panels: linear and log y.  Where a
    learner stopped (e.g. its budget was exceeded) an ``x`` is drawn at its
    last measured point, and its reason is listed in a legend under the
    panels; a learner that
    stopped before any measurement gets its ``x`` at the top of the panel, at
    the number of objects where it stopped.
    """
    prepared = _scaling_series(results)
    all_x = [float(p[0]) for _, _, pts, _ in prepared for p in pts]
    all_x += [float(at[0]) for *_, stops in prepared for (at, _r) in stops if np.isfinite(at[0])]

    with mpl.rc_context(_STYLE):
        fig = _figure(10.0, 3.9)
        axes = fig.subplots(1, 2)
        for ax, logy in zip(axes, (False, True)):
            _scaling_panel(ax, logy, prepared, all_x)
        if prepared:
            handles = [Line2D([], [], color=c, marker="o", markersize=4, label=l) for l, c, _, _ in prepared]
            fig.legend(handles=handles, loc="outside right upper", frameon=False)
            notes = [Line2D([], [], color=c, marker="x", linestyle="none", markersize=7, markeredgewidth=2,
                            label=f"{learner} stopped after {ox:g}: {reason}")
                     for learner, c, _, stops in prepared for (ox, _s), reason in stops]
            if notes:
                fig.legend(handles=notes, loc="outside lower center", ncols=2, frameon=False, fontsize=7.5)
        fig.suptitle(title, fontsize=11)
        _save(fig, path)


def _scaling_series(results: Mapping[str, Sequence[Mapping]]) -> list[tuple[str, str, np.ndarray, list]]:
    """Per learner: its name, colour, measured ``[n, 2]`` (objects, seconds) points and its stops,
    each ``((objects, seconds or None), reason)`` at the last point measured before it."""
    prepared = []
    for i, (learner, rows) in enumerate(results.items()):
        rows = sorted(rows, key=lambda r: _num(r.get("objects")))
        pts = [(_num(r["objects"]), _num(r.get("seconds"))) for r in rows
               if r.get("seconds") is not None and np.isfinite(_num(r.get("seconds")))]
        stops = []
        last = None
        for r in rows:
            s = r.get("seconds")
            if s is not None and np.isfinite(_num(s)):
                last = (_num(r["objects"]), _num(s))
            if r.get("stopped"):
                at = last if last is not None else (_num(r.get("objects")), None)
                item = (at, str(r["stopped"]))
                if item not in stops:
                    stops.append(item)
        prepared.append((learner, f"C{i % 10}", np.array(pts).reshape(-1, 2), stops))
    return prepared


def _scaling_panel(ax, logy: bool, prepared: list, all_x: list[float]) -> None:
    """One panel of Fig. 6 (linear or log y): the curves, shared x limits, an ``x`` where each learner stopped."""
    for learner, color, pts, stops in prepared:
        if len(pts):
            y = np.where(pts[:, 1] > 0, pts[:, 1], np.nan) if logy else pts[:, 1]
            ax.plot(pts[:, 0], y, color=color, marker="o", markersize=4, label=learner)
    if logy:
        ax.set_yscale("log")
        ax.set_ylabel("seconds per iteration (log scale)")
        ax.set_title("log scale")
    else:
        measured = [float(p[:, 1].max()) for _, _, p, _ in prepared if len(p)]
        top = max(measured) if measured else 1.0
        ax.set_ylim(0, top * 1.3 if top > 0 else 1.0)
        ax.set_ylabel("seconds per iteration")
        ax.set_title("linear scale")
    ax.set_xlabel("number of objects")
    ax.xaxis.get_major_locator().set_params(integer=True)
    if all_x:
        lo_x, hi_x = min(all_x), max(all_x)
        pad = max(0.5, 0.08 * (hi_x - lo_x))
        ax.set_xlim(lo_x - pad, hi_x + pad)
    if logy:
        ax.autoscale_view()
        y0, y1 = ax.get_ylim()
        ax.set_ylim(y0, y1 * 1.6)  # head room for annotations
    # The stopped markers on the curves; their reasons go in a legend under the panels.
    top_tf = blended_transform_factory(ax.transData, ax.transAxes)
    for learner, color, pts, stops in prepared:
        for (ox, sec), reason in stops:
            if sec is None or not np.isfinite(sec) or (logy and sec <= 0):
                xy, tf = (ox, 0.92), top_tf
            else:
                xy, tf = (ox, sec), ax.transData
            ax.plot([xy[0]], [xy[1]], transform=tf, marker="x", color=color, markersize=9,
                    markeredgewidth=2.2, linestyle="none", zorder=5, clip_on=False)
