"""Top-down drawing of an `lfg-house/1` house, for inspection and episode reports.

Rooms are filled by type and labelled, walls are drawn along room outlines with gaps where doors open
them, objects are drawn as their rotated footprints with their category, the goal category is
highlighted, and an optional trajectory and start pose are overlaid. Uses matplotlib's Agg canvas
directly (no pyplot, no display, no global figure state).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.patches import Patch, Polygon

from services.sim.house import House, wall_segments

__all__ = ["draw_house", "room_colour", "wall_segments"]

ROOM_COLOURS = {
    "living room": "#f6d8a8",
    "kitchen": "#c9e4b4",
    "bathroom": "#aed6f1",
    "bedroom": "#e8c6e8",
    "dining room": "#f9e79f",
    "office": "#d5d8dc",
    "hallway": "#eeeeee",
    "laundry room": "#b8e0d2",
}
UNKNOWN_ROOM_COLOURS = ("#f5b7b1", "#d7bde2", "#a9cce3", "#a3e4d7", "#f9e79f", "#edbb99", "#d5dbdb")
OBJECT_FACE = "#8d8d8d"
GOAL_FACE = "#e74c3c"
DOOR_COLOUR = "#a0522d"
TRAJECTORY_COLOUR = "#1f4fd1"
WALL_WIDTH_PT = 2.2
PIXELS_PER_METRE = 60


def room_colour(room_type: str, unknown_types: Sequence[str] = ()) -> str:
    """Fixed colour for known types; unknown types get palette colours in order of appearance."""
    if room_type in ROOM_COLOURS:
        return ROOM_COLOURS[room_type]
    index = list(unknown_types).index(room_type) if room_type in unknown_types else 0
    return UNKNOWN_ROOM_COLOURS[index % len(UNKNOWN_ROOM_COLOURS)]


def draw_house(house: House, out_png: str | Path, trajectory_xy: Sequence[Sequence[float]] | np.ndarray | None = None,
               start: Sequence[float] | None = None, goal_category: str | None = None,
               title: str | None = None) -> Path:
    """Draw the house to a PNG and return its path.

    ``start`` is (x, y) or (x, y, heading_rad); ``trajectory_xy`` an (n, 2) polyline in metres.
    """
    out_png = Path(out_png)
    xmin, ymin, xmax, ymax = house.bounds()
    pad = 0.6
    width_m, height_m = xmax - xmin + 2 * pad, ymax - ymin + 2 * pad
    legend_width_in = 2.6
    fig = Figure(figsize=(max(4.0, width_m * PIXELS_PER_METRE / 100 + legend_width_in),
                          max(3.0, height_m * PIXELS_PER_METRE / 100)), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    unknown = [t for t in dict.fromkeys(r.type for r in house.rooms) if t not in ROOM_COLOURS]

    for room in house.rooms:
        ax.add_patch(Polygon(room.vertices(), closed=True, facecolor=room_colour(room.type, unknown),
                             edgecolor="none", zorder=1))
        cx, cy = room.centroid()
        ax.text(cx, cy, room.type, ha="center", va="center", fontsize=9, color="#555555", alpha=0.75,
                fontweight="bold", zorder=2)

    walls = wall_segments(house)
    ax.add_collection(LineCollection([np.stack(w) for w in walls], colors="black", linewidths=WALL_WIDTH_PT,
                                     capstyle="round", zorder=5))
    for door in house.doors:
        seg = np.asarray(door.segment)
        ax.plot(seg[:, 0], seg[:, 1], color=DOOR_COLOUR, linewidth=1.0, linestyle=(0, (2, 1.5)), zorder=5)
        for end in seg:
            ax.plot(end[0], end[1], marker="o", markersize=2.5, color=DOOR_COLOUR, zorder=6)

    for obj in house.objects:
        is_goal = goal_category is not None and obj.category == goal_category
        ax.add_patch(Polygon(obj.footprint(), closed=True, facecolor=GOAL_FACE if is_goal else OBJECT_FACE,
                             edgecolor="#b03a2e" if is_goal else "#444444", linewidth=1.6 if is_goal else 0.5,
                             alpha=0.9 if is_goal else 0.55, zorder=3))
        ax.text(obj.center[0], obj.center[1], obj.category, ha="center", va="center",
                fontsize=5.5 if is_goal else 4.5, color="black", fontweight="bold" if is_goal else "normal",
                zorder=4, clip_on=True)

    if trajectory_xy is not None and len(trajectory_xy) > 0:
        path = np.asarray(trajectory_xy, dtype=np.float64).reshape(-1, 2)
        ax.plot(path[:, 0], path[:, 1], color=TRAJECTORY_COLOUR, linewidth=1.4, zorder=7, label="trajectory")
        ax.plot(path[-1, 0], path[-1, 1], marker="X", color=TRAJECTORY_COLOUR, markersize=7, zorder=8)
    if start is not None:
        ax.plot(start[0], start[1], marker="o", markersize=8, color="#27ae60", markeredgecolor="black",
                zorder=9, label="start")
        if len(start) >= 3:
            ax.annotate("", xy=(start[0] + 0.6 * math.cos(start[2]), start[1] + 0.6 * math.sin(start[2])),
                        xytext=(start[0], start[1]), zorder=9,
                        arrowprops={"arrowstyle": "->", "color": "#1e8449", "linewidth": 1.5})

    handles = [Patch(facecolor=room_colour(t, unknown), edgecolor="#777777", label=t)
               for t in dict.fromkeys(r.type for r in house.rooms)]
    if goal_category is not None:
        handles.append(Patch(facecolor=GOAL_FACE, edgecolor="#b03a2e", label=f"goal: {goal_category}"))
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, frameon=False)
    ax.set_xlim(xmin - pad, xmax + pad)
    ax.set_ylim(ymin - pad, ymax + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, linewidth=0.3, alpha=0.4, zorder=0)
    ax.set_title(title if title is not None else house.name, fontsize=10)
    fig.tight_layout()
    fig.savefig(out_png, dpi=fig.dpi)
    return out_png
