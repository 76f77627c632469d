"""Pictures of an episode as the robot saw it: its map, frontiers, subgoals and trajectory."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import ListedColormap  # noqa: E402

from shared.messages import Clusters, Frontiers, MapGrid, Subgoal  # noqa: E402

_OCCUPANCY_COLOURS = ListedColormap(["#d9d9d9", "#ffffff", "#303030"])  # unknown, free, occupied


def draw_episode_map(grid: MapGrid, frontiers: Frontiers | None, subgoals: list[Subgoal],
                     trajectory_xy: list[tuple[float, float]], out_png: Path, title: str = "",
                     goal_xy: np.ndarray | None = None, clusters: Clusters | None = None,
                     scores: dict[str, tuple[float, float]] | None = None) -> Path:
    """The robot's final map (robot-side knowledge only) with its path, the frontier target each decision
    chose, and the clusters with the pos/neg the scorer gave them; `goal_xy`, from the world's ground truth
    where the caller has it (the benchmark), shows where the goals were."""
    spec = grid.grid.to_spec()
    window = grid.occupancy
    placed = spec.window(grid.window_row, grid.window_col, *window.shape)
    x0, y0 = placed.origin_x_m, placed.origin_y_m
    extent = (x0, x0 + window.shape[1] * spec.cell_m, y0, y0 + window.shape[0] * spec.cell_m)
    fig, ax = plt.subplots(figsize=(8, 8 * window.shape[0] / max(1, window.shape[1]) + 0.5))
    ax.imshow(window, origin="lower", extent=extent, cmap=_OCCUPANCY_COLOURS, vmin=0, vmax=2,
              interpolation="nearest")
    if frontiers is not None:
        for f in frontiers.frontiers:
            xs, ys = spec.cell_to_world(f.cells[:, 0], f.cells[:, 1])
            ax.scatter(xs, ys, s=2, color="tab:orange")
    targets = np.array([(s.target_x_m, s.target_y_m) for s in subgoals if s.target_x_m is not None])
    if len(targets):
        ax.scatter(targets[:, 0], targets[:, 1], s=8, color="tab:purple", alpha=0.4,
                   label="frontier chosen at each step")
    for cluster in clusters.clusters if clusters is not None else []:
        said = (scores or {}).get(cluster.key)
        ax.scatter(cluster.center_x_m, cluster.center_y_m, marker="D", s=28, color="darkorange", zorder=4)
        ax.annotate(", ".join(cluster.labels) + (f"\npos {said[0]:.2f} neg {said[1]:.2f}" if said else ""),
                    (cluster.center_x_m, cluster.center_y_m), xytext=(4, 4), textcoords="offset points", fontsize=7,
                    color="saddlebrown")
    if goal_xy is not None and len(goal_xy):
        ax.scatter(goal_xy[:, 0], goal_xy[:, 1], s=3, marker="s", color="gold", label="goal (truth)")
    if trajectory_xy:
        path = np.asarray(trajectory_xy)
        ax.plot(path[:, 0], path[:, 1], color="tab:blue", linewidth=1.5, label="trajectory")
        ax.scatter(*path[0], color="tab:green", s=40, zorder=3, label="start")
        ax.scatter(*path[-1], color="tab:red", s=40, zorder=3, label="end")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(title)
    fig.tight_layout()
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png
