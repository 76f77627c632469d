"""An episode's picture (lab/plots.py): the robot's map with its path, and the goals where the caller knows them."""

from __future__ import annotations

import cv2
import numpy as np

from lab.plots import draw_episode_map
from shared.geometry import GridSpec, Pose2D
from shared.messages import GridInfo, MapGrid, WirePose


def _map_grid() -> MapGrid:
    spec = GridSpec(0.0, 0.0, 0.05, 100, 100)
    occupancy = np.ones((100, 100), dtype=np.uint8)  # all free: only the drawing's own colours stand out
    occupancy[:, :2] = 2
    return MapGrid(robot_id="r1", seq=1, stamp_s=0.0, episode_id="e", frame_id=0, pose=WirePose.of(Pose2D(0, 0, 0)),
                   grid=GridInfo.of(spec), window_row=0, window_col=0, occupancy=occupancy)


def _gold_pixels(path) -> int:
    image = cv2.imread(str(path))  # BGR; matplotlib's gold is (255, 215, 0) in RGB
    return int(np.all(np.abs(image.astype(int) - (0, 215, 255)) <= 12, axis=2).sum())


def test_the_goals_are_drawn_only_where_the_caller_gives_them(tmp_path):
    path = [(1.0, 1.0), (2.0, 1.5), (3.0, 3.0)]
    goals = np.array([[4.0 + dx, 4.0 + dy] for dx in np.arange(0, 0.3, 0.05) for dy in np.arange(0, 0.3, 0.05)])
    without = draw_episode_map(_map_grid(), None, [], path, tmp_path / "without.png", title="t")
    with_goals = draw_episode_map(_map_grid(), None, [], path, tmp_path / "nested" / "with.png", title="t",
                                  goal_xy=goals)
    assert with_goals == tmp_path / "nested" / "with.png"
    assert _gold_pixels(without) == 0
    assert _gold_pixels(with_goals) > 50
