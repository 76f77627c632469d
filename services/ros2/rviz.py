"""What LFG thinks, as RViz and Foxglove draw it: the robot's map as a nav_msgs/OccupancyGrid and the
frontiers, the subgoal and the clusters (labels with their pos/neg scores) as one MarkerArray.
Pure: our messages in, rosbags message objects out."""

from __future__ import annotations

from typing import Any

from shared.messages import Clusters, ClusterScore, Frontiers, MapGrid, Subgoal

from .codec import RosCodec
from .convert import marker, marker_array, occupancy_grid

DELETE_ALL, SPHERE, POINTS, TEXT = 3, 2, 8, 9  # visualization_msgs/Marker's action and type constants
FRONTIER_COLOUR, SUBGOAL_COLOUR, CLUSTER_COLOUR = (0.1, 0.5, 1.0), (0.1, 0.9, 0.2), (1.0, 0.6, 0.1)


def map_message(codec: RosCodec, grid: MapGrid, stamp: float, frame_id: str) -> Any:
    """The window of known cells, placed where it lies in the world."""
    spec = grid.grid.to_spec().window(grid.window_row, grid.window_col, *grid.occupancy.shape)
    return occupancy_grid(codec, grid.occupancy, spec, stamp, frame_id)


def markers_message(codec: RosCodec, frontiers: Frontiers | None, clusters: Clusters | None,
                    scores: dict[str, ClusterScore], subgoal: Subgoal | None, stamp: float, frame_id: str) -> Any:
    """All markers of one decision; the first clears those of the decision before."""
    common = {"stamp": stamp, "frame_id": frame_id}
    markers = [marker(codec, ns="lfg", marker_id=0, kind=SPHERE, action=DELETE_ALL, **common)]
    if frontiers is not None and frontiers.frontiers:
        markers.append(marker(codec, ns="frontiers", marker_id=1, kind=POINTS, scale_m=0.15, colour=FRONTIER_COLOUR,
                              points=[(f.centroid_x_m, f.centroid_y_m) for f in frontiers.frontiers], **common))
    if subgoal is not None and subgoal.target_x_m is not None and subgoal.target_y_m is not None:
        markers.append(marker(codec, ns="subgoal", marker_id=2, kind=SPHERE, scale_m=0.35, colour=SUBGOAL_COLOUR,
                              position=(subgoal.target_x_m, subgoal.target_y_m),
                              text=f"{subgoal.mode} h={subgoal.h:.1f}" if subgoal.h is not None else subgoal.mode,
                              **common))
    for i, cluster in enumerate(clusters.clusters if clusters is not None else []):
        score = scores.get(cluster.key)
        text = ", ".join(cluster.labels) + (f"  pos {score.pos:.2f} neg {score.neg:.2f}" if score else "")
        markers.append(marker(codec, ns="clusters", marker_id=100 + i, kind=TEXT, scale_m=0.25,
                              colour=CLUSTER_COLOUR, position=(cluster.center_x_m, cluster.center_y_m), text=text,
                              **common))
    return marker_array(codec, markers)
