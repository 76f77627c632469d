"""The planner's decision core (services/planner/decision.py, memory.py, fields.py), without a router."""

from __future__ import annotations

import numpy as np
import pytest

from services.planner.decision import Decider, Decision
from services.planner.memory import SearchMemory, note_reached_target, unexhausted
from services.planner.scorebook import ClusterScores
from services.planner.step import StepInputs
from shared.actions import Action
from shared.config import PlannerSettings
from shared.geometry import FREE, OCCUPIED, GridSpec, Pose2D
from shared.messages import FrontierInfo, Frontiers, GridInfo, MapGrid, WirePose

CELL_M = 0.05
ROOM = GridSpec(0.0, 0.0, CELL_M, 100, 100)  # 5 m x 5 m, all free unless a test says otherwise
CENTRE = (50, 50)
EAST = (50, 70)  # 1 m east of the centre
WEST = (50, 10)  # 2 m west of it


def _xy(cell: tuple[int, int], spec: GridSpec = ROOM) -> tuple[float, float]:
    x_m, y_m = spec.cell_to_world(*cell)
    return float(x_m), float(y_m)


def _step(frontier_cells: list[tuple[int, int]], pose: Pose2D, occupancy: np.ndarray | None = None,
          spec: GridSpec = ROOM) -> StepInputs:
    """A step with one single-cell frontier per entry of frontier_cells (frontier ids 0, 1, ...)."""
    occupancy = np.full(spec.shape, FREE, dtype=np.uint8) if occupancy is None else occupancy
    envelope = {"robot_id": "t1", "seq": 0, "stamp_s": 0.0, "episode_id": "e1", "frame_id": 0}
    grid = MapGrid(**envelope, pose=WirePose.of(pose), grid=GridInfo.of(spec), window_row=0, window_col=0,
                   occupancy=occupancy)
    infos = [FrontierInfo(id=i, centroid_x_m=_xy(c, spec)[0], centroid_y_m=_xy(c, spec)[1], size_cells=1,
                          cells=np.array([c], dtype=np.int32)) for i, c in enumerate(frontier_cells)]
    return StepInputs(0.0, grid=grid, frontiers=Frontiers(**envelope, frontiers=infos, goal_sighted=False))


def _scores(*clusters: tuple[tuple[float, float], float, float]) -> ClusterScores:
    """ClusterScores of (centre xy, pos, neg) rows."""
    return ClusterScores(np.array([c for c, _, _ in clusters], dtype=np.float64).reshape(-1, 2),
                         np.array([p for _, p, _ in clusters], dtype=np.float64),
                         np.array([n for _, _, n in clusters], dtype=np.float64))


def _decide(policy: str, step: StepInputs, scores: ClusterScores = ClusterScores.none(),
            memory: SearchMemory | None = None, decider: Decider | None = None) -> Decision:
    decider = decider or Decider.from_settings(PlannerSettings(policy=policy))
    memory = SearchMemory() if memory is None else memory
    return decider.decide(step, step.grid.pose.to_pose(), step.grid.grid.to_spec(), memory, scores)


@pytest.fixture()
def centre() -> Pose2D:
    return Pose2D(*_xy(CENTRE), 0.0)


def test_fbe_heads_for_the_nearest_frontier(centre):
    decision = _decide("fbe", _step([WEST, EAST], centre))
    assert decision.subgoal["mode"] == "explore" and decision.subgoal["frontier_id"] == 1
    assert decision.subgoal["h"] == pytest.approx(-1.0, abs=0.01)  # minus the distance: no language scores
    assert (decision.subgoal["target_x_m"], decision.subgoal["target_y_m"]) == pytest.approx(_xy(EAST))
    assert decision.action == Action.MOVE_FORWARD  # the robot faces east already


def test_lfg_prefers_the_frontier_near_a_likely_cluster_over_a_nearer_one(centre):
    decision = _decide("lfg", _step([WEST, EAST], centre), _scores((_xy(WEST), 0.5, 0.0)))
    assert decision.subgoal["frontier_id"] == 0
    assert decision.subgoal["h"] == pytest.approx(300 * 0.5 - 2.0, abs=0.01)
    assert decision.action in (Action.TURN_LEFT, Action.TURN_RIGHT)  # west lies behind the robot


def test_a_cluster_beyond_delta_gives_its_frontier_no_bonus_and_one_within_delta_does(centre):
    x_m, y_m = _xy(WEST)
    beyond = _decide("lfg", _step([WEST, EAST], centre), _scores(((x_m, y_m + 2.05), 1.0, 0.0)))
    within = _decide("lfg", _step([WEST, EAST], centre), _scores(((x_m, y_m + 1.95), 1.0, 0.0)))
    assert beyond.subgoal["frontier_id"] == 1 and beyond.subgoal["h"] == pytest.approx(-1.0, abs=0.01)
    assert within.subgoal["frontier_id"] == 0


def test_unscored_clusters_leave_the_frontier_at_minus_its_distance(centre):
    decision = _decide("lfg", _step([WEST, EAST], centre), _scores((_xy(WEST), np.nan, np.nan)))
    assert decision.subgoal["frontier_id"] == 1 and decision.subgoal["h"] == pytest.approx(-1.0, abs=0.01)


def test_a_negative_score_turns_lfg_away_from_a_frontier(centre):
    decision = _decide("lfg", _step([WEST, EAST], centre),
                       _scores((_xy(WEST), 0.0, 0.0), (_xy(EAST), 0.0, 0.5)))
    assert decision.subgoal["frontier_id"] == 0
    assert decision.subgoal["h"] == pytest.approx(-2.0, abs=0.01)


def test_greedy_heads_for_the_named_cluster_where_lfg_is_turned_away_by_its_negative_score(centre):
    scores = _scores((_xy(WEST), 0.2, 0.9), (_xy(EAST), 0.1, 0.0))
    greedy = _decide("greedy", _step([WEST, EAST], centre), scores)
    lfg = _decide("lfg", _step([WEST, EAST], centre), scores)
    assert greedy.subgoal["frontier_id"] == 0 and greedy.subgoal["h"] == pytest.approx(0.0)  # on the cluster
    assert lfg.subgoal["frontier_id"] == 1


def test_greedy_is_fbe_while_no_cluster_is_named(centre):
    decision = _decide("greedy", _step([WEST, EAST], centre), _scores((_xy(WEST), 0.0, 0.3)))
    assert decision.subgoal["frontier_id"] == 1


def test_the_robot_stops_next_to_a_mapped_goal(centre):
    memory = SearchMemory(goal_points=np.array([[centre.x_m + 0.5, centre.y_m]]))
    decision = _decide("lfg", _step([WEST], centre), memory=memory)
    assert decision.action == Action.STOP and decision.subgoal["mode"] == "goal"
    assert memory.outcome == "stopped_at_goal"


def test_a_mapped_goal_out_of_reach_of_stopping_is_approached_instead_of_the_frontiers(centre):
    memory = SearchMemory(goal_points=np.array([[centre.x_m + 2.0, centre.y_m]]))
    decision = _decide("lfg", _step([WEST], centre), _scores((_xy(WEST), 1.0, 0.0)), memory=memory)
    assert decision.subgoal["mode"] == "goal" and decision.action == Action.MOVE_FORWARD
    assert centre.x_m + 1.2 < decision.subgoal["target_x_m"] < centre.x_m + 1.4  # 0.7 m short, less a cell
    assert memory.outcome == "running"


def test_with_nothing_reachable_the_robot_looks_all_around_then_stops(centre):
    decider, memory = Decider.from_settings(PlannerSettings()), SearchMemory()
    actions = [_decide("fbe", _step([], centre), memory=memory, decider=decider).action for _ in range(13)]
    assert actions == [Action.TURN_LEFT] * 12 + [Action.STOP]  # 12 turns of 30 deg
    assert memory.outcome == "running"  # the shell names a STOP without a goal


def test_collision_patches_that_wall_the_robot_in_are_forgotten_with_the_target_it_drove_at(centre):
    rows, cols = np.indices(ROOM.shape)
    ring = np.abs(np.hypot(rows - CENTRE[0], cols - CENTRE[1]) - 12.0) <= 0.5  # 0.6 m round the robot
    memory = SearchMemory(collision_cells={(int(r), int(c)) for r, c in np.argwhere(ring)},
                          last_explore_target=(0.5, 0.5))
    decision = _decide("fbe", _step([WEST, EAST], centre), memory=memory)
    assert decision.patches_forgotten == 1 and not memory.collision_cells
    assert memory.exhausted_targets == [(0.5, 0.5)] and memory.last_explore_target is None
    assert decision.subgoal["frontier_id"] == 1


def test_a_gap_only_the_tight_map_opens_is_planned_through_and_reported(centre):
    occupancy = np.full(ROOM.shape, FREE, dtype=np.uint8)
    occupancy[:, 60] = OCCUPIED
    occupancy[46:54, 60] = FREE  # 0.40 m for a 0.36 m robot; radius + margin need 0.46 m
    decision = _decide("fbe", _step([(50, 80)], centre, occupancy))
    assert decision.tight_plan and decision.subgoal["mode"] == "explore"
    assert not _decide("fbe", _step([(50, 40)], centre, occupancy)).tight_plan


def test_three_blocked_forward_steps_start_the_heading_escape(centre):
    decider = Decider.from_settings(PlannerSettings())
    for _ in range(3):
        decider.collisions.observe(centre, Action.MOVE_FORWARD, centre, ROOM)
        decider.escape.note_blocked(centre)
    memory = SearchMemory(last_target=_xy(EAST))
    decision = _decide("fbe", _step([EAST], centre), memory=memory, decider=decider)
    # east, straight ahead, is blocked here: of the two headings 30 deg off it, the left one first
    assert decision.subgoal["mode"] == "recover"
    assert decision.action == decision.escape_action == Action.TURN_LEFT


def test_a_target_still_a_frontier_after_a_full_turn_at_it_is_given_up(centre):
    memory = SearchMemory(last_subgoal={"mode": "explore", "target_x_m": centre.x_m + 0.2, "target_y_m": centre.y_m})
    for _ in range(11):
        note_reached_target(memory, centre, reached_m=0.5, full_turn_steps=12)
    assert memory.exhausted_targets == []
    note_reached_target(memory, centre, reached_m=0.5, full_turn_steps=12)
    assert memory.exhausted_targets == [(centre.x_m + 0.2, centre.y_m)] and memory.near_target_steps == 0


def test_frontier_cells_near_a_given_up_target_are_left_out():
    cells = np.array([WEST, EAST, (50, 75)], dtype=np.int32)
    kept = unexhausted(cells, ROOM, [_xy(EAST)], reached_m=0.5)
    assert kept.dtype == np.int64 and kept.tolist() == [list(WEST)]
    assert unexhausted(cells, ROOM, [], reached_m=0.5).tolist() == cells.tolist()


def test_a_subgoal_that_leaves_an_unreached_target_for_one_behind_counts_as_a_turn_back(centre):
    memory = SearchMemory()
    explore = {"mode": "explore", "target_x_m": _xy(EAST)[0], "target_y_m": _xy(EAST)[1]}
    assert not memory.note_subgoal(centre, explore, reached_m=0.5)
    back = {"mode": "explore", "target_x_m": _xy(WEST)[0], "target_y_m": _xy(WEST)[1]}
    assert memory.note_subgoal(centre, back, reached_m=0.5) and memory.turn_backs == 1
    assert memory.last_explore_target == memory.last_target == _xy(WEST) and memory.last_subgoal is back
    recover = {"mode": "recover", "target_x_m": None, "target_y_m": None}
    assert not memory.note_subgoal(centre, recover, reached_m=0.5)
    assert memory.last_explore_target == _xy(WEST)  # survives the recovery turns in between
