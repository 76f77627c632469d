"""A planning step's inputs (services/planner/step.py): when a step is complete, and what it stops waiting for."""

from __future__ import annotations

import numpy as np
import pytest

from services.planner.step import StepInputs
from shared.geometry import FREE, GridSpec, Pose2D
from shared.messages import Clusters, Frontiers, GoalSighting, GridInfo, MapGrid, WirePose

ENVELOPE = {"robot_id": "t1", "seq": 0, "stamp_s": 0.0, "episode_id": "e1", "frame_id": 3}


def _grid(without_detections: bool = False) -> MapGrid:
    return MapGrid(**ENVELOPE, pose=WirePose.of(Pose2D(0.5, 0.5, 0.0)), grid=GridInfo.of(GridSpec(0, 0, 0.05, 20, 20)),
                   window_row=0, window_col=0, occupancy=np.full((20, 20), FREE, dtype=np.uint8),
                   without_detections=without_detections)


def _frontiers(goal_sighted: bool = False) -> Frontiers:
    return Frontiers(**ENVELOPE, frontiers=[], goal_sighted=goal_sighted)


CLUSTERS = Clusters(**ENVELOPE, goal_category="bed", threshold_m=1.0, clusters=[])
GOAL = GoalSighting(**ENVELOPE, category="bed", points_xy=[[0.5, 0.6]])


def test_a_step_is_complete_with_its_grid_clusters_and_frontiers_from_the_last_of_them():
    step = StepInputs(10.0)
    step.receive("frontiers", _frontiers(), now_s=10.1)
    step.receive("grid", _grid(), now_s=10.2)
    assert not step.map_complete() and step.map_complete_s is None
    step.receive("clusters", CLUSTERS, now_s=10.3)
    assert step.map_complete() and step.map_complete_s == 10.3
    step.receive("grid", _grid(), now_s=10.4)  # a repeat does not restart the scores wait
    assert step.map_complete_s == 10.3


def test_a_step_whose_frontiers_announce_the_goal_waits_for_the_sighting():
    step = StepInputs(0.0)
    for attribute, message in (("grid", _grid()), ("clusters", CLUSTERS), ("frontiers", _frontiers(True))):
        step.receive(attribute, message, now_s=0.1)
    assert not step.map_complete()
    step.receive("goal", GOAL, now_s=0.2)
    assert step.map_complete_s == 0.2


def test_a_message_a_step_does_not_hold_is_refused():
    with pytest.raises(ValueError, match="pose"):
        StepInputs(0.0).receive("pose", _grid(), now_s=0.0)


def test_a_complete_step_times_out_on_its_scores_and_an_incomplete_one_on_its_inputs():
    complete = StepInputs(0.0, grid=_grid(), clusters=CLUSTERS, frontiers=_frontiers(), map_complete_s=1.0)
    assert complete.overdue(1.5, scores_wait_s=1.0, inputs_wait_s=0.1) is None
    assert complete.overdue(2.5, scores_wait_s=1.0, inputs_wait_s=0.1) == "scores"
    incomplete = StepInputs(0.0, grid=_grid(), frontiers=_frontiers())
    assert incomplete.overdue(1.5, scores_wait_s=0.0, inputs_wait_s=2.0) is None
    assert incomplete.overdue(2.5, scores_wait_s=0.0, inputs_wait_s=2.0) == "inputs"
    # without its grid or frontiers there is nothing to decide on: it waits on
    assert StepInputs(0.0, grid=_grid()).overdue(99.0, scores_wait_s=0.0, inputs_wait_s=2.0) is None


def test_a_step_counts_the_input_it_timed_out_on_and_detections_its_grid_was_mapped_without():
    assert StepInputs(0.0, grid=_grid()).given_up(None) == []
    assert StepInputs(0.0, grid=_grid()).given_up("scores") == ["scores"]
    assert StepInputs(0.0, grid=_grid(without_detections=True)).given_up("inputs") == ["inputs", "detections"]
