"""The planner's heading escape after a blocked step, near the goal and while exploring (on a real bus session)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from services.planner.episode import EpisodePlan
from services.planner.fields import desired_yaw, distance_field
from services.planner.service import PlannerService
from shared.actions import Action
from shared.bus import Inbox
from shared.config import BusSettings, PlannerSettings
from shared.geometry import FREE, OCCUPIED, GridSpec, Pose2D
from shared.messages import FrontierInfo
from shared.runner import ServiceContext, ServiceMetrics

pytestmark = pytest.mark.integration

CELL_M = 0.05


@pytest.fixture()
def planner(session) -> PlannerService:
    service = PlannerService(PlannerSettings())
    service.setup(ServiceContext("planner", BusSettings(robot_id="escape1"), session, ServiceMetrics("planner"),
                                 Inbox()))
    service.plan = EpisodePlan("e1")
    return service


def _wall_with_a_way_round() -> tuple[np.ndarray, GridSpec]:
    """A wall across the room from its low edge (rows 0..45 of column 30): the way east goes round its end."""
    occupancy = np.full((60, 100), FREE, dtype=np.uint8)
    occupancy[:46, 30] = OCCUPIED
    return occupancy, GridSpec(0.0, 0.0, CELL_M, 60, 100)


def _inputs(occupancy: np.ndarray, spec: GridSpec) -> SimpleNamespace:
    """What _choose reads of a step's inputs: the map window and one frontier beyond the wall."""
    x_m, y_m = spec.cell_to_world(25, 90)
    frontier = FrontierInfo(id=0, centroid_x_m=float(x_m), centroid_y_m=float(y_m), size_cells=1,
                            cells=np.array([[25, 90]], dtype=np.int32))
    return SimpleNamespace(grid=SimpleNamespace(occupancy=occupancy, window_row=0, window_col=0),
                           frontiers=SimpleNamespace(frontiers=[frontier]), clusters=None)


def _blocked_at(planner: PlannerService, pose: Pose2D, spec: GridSpec) -> None:
    """One forward step that did not move, fed to the planner as _step does."""
    planner.collisions.observe(pose, Action.MOVE_FORWARD, pose, spec)
    planner.escape.note_blocked(pose)


def test_near_the_goal_one_blocked_step_starts_the_escape_toward_the_goal_itself(planner):
    occupancy, spec = _wall_with_a_way_round()
    pose = Pose2D(*spec.cell_to_world(30, 20), 0.0)
    goal = np.array([spec.cell_to_world(25, 45)], dtype=np.float64)
    planner.plan.goal_points = goal
    planner.plan.last_target = (float(goal[0, 0]), float(goal[0, 1]))
    _blocked_at(planner, pose, spec)
    action, subgoal = planner._choose(_inputs(occupancy, spec), pose, spec)
    # The path round the wall's end leaves to the left (rows > 45); the goal lies 11 deg right of the blocked
    # heading, so the escape turns right, toward it, not along the detour.
    assert subgoal["mode"] == "recover"
    assert action == Action.TURN_RIGHT
    inflation, plan = planner.decider.params.inflation, planner.plan
    path_yaw = desired_yaw(plan.last_target, lambda tight: distance_field(
        occupancy, spec, pose, (0, 0), plan.collision_cells, inflation, tight=tight), spec, pose,
        planner.settings.lookahead_m)
    assert path_yaw > np.radians(30.0)


def test_while_exploring_one_blocked_step_does_not_start_the_escape(planner):
    occupancy, spec = _wall_with_a_way_round()
    pose = Pose2D(*spec.cell_to_world(30, 20), 0.0)
    x_m, y_m = spec.cell_to_world(25, 90)
    planner.plan.last_target = (float(x_m), float(y_m))
    _blocked_at(planner, pose, spec)
    action, subgoal = planner._choose(_inputs(occupancy, spec), pose, spec)
    assert subgoal["mode"] == "explore"
    assert action == Action.TURN_LEFT  # along the path round the wall's end
