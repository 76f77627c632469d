"""Message contracts of the bus, defined once (docs/architecture.md, "Payload conventions"): the parts messages
are made of, the messages, and the type each stream carries.

How they travel (msgpack envelope, arrays as (dtype, shape, bytes), validation on decode) is
``shared/wire.py``.
"""

from __future__ import annotations

import hashlib
import math
from typing import Annotated, Any, ClassVar, Literal

import numpy as np
from pydantic import Field, field_validator, model_validator

from shared.actions import Action
from shared.geometry import CameraModel, GridSpec, Pose2D
from shared.wire import MB, EpisodeId, Fraction, Label, Message, Metres, NonNegInt, WireArray, WireModel

# Services take the codec from here with the message types; `name as name` says it is imported for them.
from shared.wire import DecodeError as DecodeError
from shared.wire import decode as decode
from shared.wire import encode as encode

# ----------------------------------------------------------------------------------------------
# Parts


class WirePose(WireModel):
    x_m: Metres
    y_m: Metres
    yaw_rad: Annotated[float, Field(ge=-4 * math.pi, le=4 * math.pi)]

    @classmethod
    def of(cls, pose: Pose2D) -> "WirePose":
        return cls(x_m=float(pose.x_m), y_m=float(pose.y_m), yaw_rad=float(pose.yaw_rad))

    def to_pose(self) -> Pose2D:
        return Pose2D(self.x_m, self.y_m, self.yaw_rad)


class CameraInfo(WireModel):
    """A pinhole camera as a ROS CameraInfo gives it (fx, fy, cx, cy in pixels), with its height and range."""

    width_px: Annotated[int, Field(ge=8, le=1280)]
    height_px: Annotated[int, Field(ge=8, le=960)]
    fx_px: Annotated[float, Field(gt=1.0, le=1e5)]
    fy_px: Annotated[float, Field(gt=1.0, le=1e5)]
    cx_px: Annotated[float, Field(ge=-1e4, le=1e4)]
    cy_px: Annotated[float, Field(ge=-1e4, le=1e4)]
    height_m: Annotated[float, Field(gt=0.0, le=3.0)]
    min_depth_m: Annotated[float, Field(ge=0.0)]
    max_depth_m: Annotated[float, Field(gt=0.0, le=100.0)]

    @classmethod
    def of(cls, camera: CameraModel) -> "CameraInfo":
        return cls(width_px=camera.width_px, height_px=camera.height_px, fx_px=camera.focal_px,
                   fy_px=camera.focal_y_px, cx_px=camera.cx, cy_px=camera.cy, height_m=camera.height_m,
                   min_depth_m=camera.min_depth_m, max_depth_m=camera.max_depth_m)

    def to_camera(self) -> CameraModel:
        return CameraModel.from_intrinsics(**self.model_dump())


class GridInfo(WireModel):
    origin_x_m: Metres
    origin_y_m: Metres
    cell_m: Annotated[float, Field(gt=0.005, le=1.0)]
    rows: Annotated[int, Field(ge=1, le=4096)]
    cols: Annotated[int, Field(ge=1, le=4096)]

    @classmethod
    def of(cls, spec: GridSpec) -> "GridInfo":
        return cls(origin_x_m=spec.origin_x_m, origin_y_m=spec.origin_y_m, cell_m=spec.cell_m,
                   rows=spec.rows, cols=spec.cols)

    def to_spec(self) -> GridSpec:
        return GridSpec(**self.model_dump())


class Detection(WireModel):
    label: Label
    box_xyxy: Annotated[list[NonNegInt], Field(min_length=4, max_length=4)]  # x0, y0, x1, y1 inclusive
    mask_px: NonNegInt
    x_m: Metres
    y_m: Metres
    depth_m: Annotated[float, Field(ge=0.0, le=100.0)]
    confidence: Fraction


class FrontierInfo(WireModel):
    id: NonNegInt
    centroid_x_m: Metres
    centroid_y_m: Metres
    size_cells: NonNegInt
    cells: WireArray("int32", 2, 64 * 1024, trailing=(2,))  # (row, col) in the map grid


class ClusterInfo(WireModel):
    id: NonNegInt
    key: Annotated[str, Field(min_length=1, max_length=2048)]
    labels: Annotated[list[Label], Field(min_length=1, max_length=32)]
    center_x_m: Metres
    center_y_m: Metres
    instance_count: Annotated[int, Field(ge=1)]


class InstanceInfo(WireModel):
    id: NonNegInt
    label: Label
    x_m: Metres
    y_m: Metres
    sightings: Annotated[int, Field(ge=1)]


class ClusterScore(WireModel):
    key: Annotated[str, Field(min_length=1, max_length=2048)]
    pos: Fraction
    neg: Fraction


# ----------------------------------------------------------------------------------------------
# Messages

class Frame(Message):
    """One egocentric observation as a robot's camera and odometry give it: RGB, depth, intrinsics, pose.

    No ground truth: what a segmentation node (or the sim, standing in for a perfect one) says about the
    pixels comes on its own stream (Segmentation)."""

    kind: ClassVar[str] = "frame"
    episode_id: EpisodeId
    frame_id: NonNegInt
    step: NonNegInt
    pose: WirePose
    camera: CameraInfo
    rgb: WireArray("uint8", 3, 8 * MB, trailing=(3,))
    depth: WireArray("float32", 2, 8 * MB)  # metres along the optical axis; 0: no return (the wire has no NaN)

    @model_validator(mode="after")
    def _shapes_match_camera(self) -> "Frame":
        _check_image_shape(self, ("rgb", "depth"))
        if (self.depth < 0).any():
            raise ValueError("negative depth")
        return self


class Segmentation(Message):
    """Instance segmentation of one frame, as a segmentation node publishes it: an image of instance ids
    (0: nothing) and the label of each id. The sim publishes its own, exact (the paper's simulated runs
    use ground-truth semantics); on a robot it comes from a segmentation node through the bridge."""

    kind: ClassVar[str] = "segmentation"
    episode_id: EpisodeId
    frame_id: NonNegInt
    camera: CameraInfo
    instance_ids: WireArray("int32", 2, 8 * MB)
    labels: Annotated[dict[int, Label], Field(max_length=4096)]

    @model_validator(mode="after")
    def _shape_matches_camera(self) -> "Segmentation":
        _check_image_shape(self, ("instance_ids",))
        return self


def _check_image_shape(message: Frame | Segmentation, fields: tuple[str, ...]) -> None:
    expected = (message.camera.height_px, message.camera.width_px)
    for name in fields:
        if tuple(getattr(message, name).shape[:2]) != expected:
            raise ValueError(f"{name} is {getattr(message, name).shape[:2]}, camera says {expected}")


class Task(Message):
    """What the robot is looking for in the current episode."""

    kind: ClassVar[str] = "task"
    episode_id: EpisodeId
    goal_category: Label
    max_steps: Annotated[int, Field(ge=1, le=100_000)]


class Detections(Message):
    kind: ClassVar[str] = "detections"
    episode_id: EpisodeId
    frame_id: NonNegInt
    pose: WirePose
    detections: Annotated[list[Detection], Field(max_length=256)]


class MapGrid(Message):
    """Occupancy codes (0 unknown, 1 free, 2 occupied) of the window of the map that holds known cells."""

    kind: ClassVar[str] = "map_grid"
    episode_id: EpisodeId
    frame_id: NonNegInt
    pose: WirePose
    grid: GridInfo
    window_row: NonNegInt
    window_col: NonNegInt
    occupancy: WireArray("uint8", 2, 16 * MB)
    without_detections: bool = False  # mapped once its detections had waited too long: timing shaped the map

    @model_validator(mode="after")
    def _window_inside_grid(self) -> "MapGrid":
        rows, cols = self.occupancy.shape
        if self.window_row + rows > self.grid.rows or self.window_col + cols > self.grid.cols:
            raise ValueError("occupancy window exceeds the grid")
        if self.occupancy.size and int(self.occupancy.max()) > 2:
            raise ValueError("occupancy codes must be 0, 1 or 2")
        return self

    def full_grid(self) -> np.ndarray:
        cells = np.zeros((self.grid.rows, self.grid.cols), dtype=np.uint8)
        rows, cols = self.occupancy.shape
        cells[self.window_row:self.window_row + rows, self.window_col:self.window_col + cols] = self.occupancy
        return cells


class MapSnapshot(Message):
    """A lower-rate picture of the map for inspection: occupancy, semantic labels and instances."""

    kind: ClassVar[str] = "map_snapshot"
    episode_id: EpisodeId
    frame_id: NonNegInt
    grid: GridInfo
    window_row: NonNegInt
    window_col: NonNegInt
    occupancy_png: Annotated[bytes, Field(max_length=8 * MB)]
    semantic_labels: Annotated[list[Label], Field(max_length=256)]
    semantic_png: Annotated[bytes, Field(max_length=8 * MB)]  # 16-bit PNG of label index + 1, 0 = none
    instances: Annotated[list[InstanceInfo], Field(max_length=4096)]


class Frontiers(Message):
    kind: ClassVar[str] = "frontiers"
    episode_id: EpisodeId
    frame_id: NonNegInt
    frontiers: Annotated[list[FrontierInfo], Field(max_length=1024)]
    goal_sighted: bool  # a GoalSighting for the same frame precedes this message


class Clusters(Message):
    kind: ClassVar[str] = "clusters"
    episode_id: EpisodeId
    frame_id: NonNegInt
    goal_category: Label | None
    threshold_m: Annotated[float, Field(gt=0.0)]
    clusters: Annotated[list[ClusterInfo], Field(max_length=256)]

    def set_key(self) -> str:
        """Identity of this cluster set by content (goal and label sets), as the scorer echoes it back.

        The planner waits for scores by it, and the LLM service polls each distinct set once: two frames
        with the same clusters share it, whatever the clusters' ids, order or centres.
        """
        text = "\n".join([self.goal_category or ""] + sorted(c.key for c in self.clusters))
        return hashlib.sha256(text.encode()).hexdigest()[:16]


class GoalSighting(Message):
    kind: ClassVar[str] = "goal_sighting"
    episode_id: EpisodeId
    frame_id: NonNegInt
    category: Label
    points_xy: Annotated[list[Annotated[list[Metres], Field(min_length=2, max_length=2)]],
                         Field(min_length=1, max_length=256)]


class Scores(Message):
    """Per-cluster language scores, keyed by the cluster's content (its label set), not its position."""

    kind: ClassVar[str] = "scores"
    episode_id: EpisodeId
    frame_id: NonNegInt
    goal_category: Label
    variant: Annotated[str, Field(min_length=1, max_length=64)]
    set_key: Annotated[str, Field(min_length=1, max_length=64)]  # Clusters.set_key() of the set answered
    scores: Annotated[list[ClusterScore], Field(max_length=256)]
    unscored: Annotated[list[Annotated[str, Field(max_length=2048)]], Field(max_length=256)] = []
    reasonings: Annotated[list[Annotated[str, Field(max_length=1000)]], Field(max_length=8)] = []
    llm_requests: NonNegInt = 0  # requests this answer cost (0 when it came from the cache)
    llm_tokens: NonNegInt = 0  # prompt and completion
    llm_prompt_tokens: NonNegInt = 0
    cached: bool = False
    latency_s: Annotated[float, Field(ge=0.0)] = 0.0


class ActionCommand(Message):
    kind: ClassVar[str] = "action"
    episode_id: EpisodeId
    frame_id: NonNegInt  # the frame this action answers
    action: Action

    @field_validator("action", mode="before")
    @classmethod
    def _action_code(cls, value: Any) -> Action:
        if isinstance(value, bool) or not isinstance(value, int) or value not in Action._value2member_map_:
            raise ValueError(f"unknown action {value!r}")
        return Action(value)


Mode = Literal["explore", "goal", "recover", "done"]


class FrontierH(WireModel):
    id: NonNegInt
    h: float  # h(f) of the frontier, as the planner ranked it


class Subgoal(Message):
    kind: ClassVar[str] = "subgoal"
    episode_id: EpisodeId
    frame_id: NonNegInt
    mode: Mode
    target_x_m: Metres | None
    target_y_m: Metres | None
    frontier_id: NonNegInt | None
    h: float | None
    frontier_count: NonNegInt
    frontier_h: Annotated[list[FrontierH], Field(max_length=1024)] = []  # every reachable frontier's h(f)


TimeoutKind = Literal["scores", "inputs", "detections"]


class EpisodeStatus(Message):
    kind: ClassVar[str] = "status"
    episode_id: EpisodeId
    frame_id: NonNegInt
    steps: NonNegInt
    path_length_m: Annotated[float, Field(ge=0.0)]
    outcome: Literal["running", "stopped_at_goal", "stopped_nothing_left", "stopped_unreachable"]
    llm_requests: NonNegInt = 0  # what the scores this planner used in this episode cost
    llm_tokens: NonNegInt = 0
    turn_backs: NonNegInt = 0  # unreached frontier targets left for one behind the robot
    # clusters whose scores drew the robot off the nearest frontier, reached with the goal not in the map
    language_misses: NonNegInt = 0
    # steps decided when an input was given up on (scores, map inputs, or a frame's detections came too late):
    # in lockstep with a scores wait, any such step means the episode depended on the machine's speed
    timed_out_steps: NonNegInt = 0
    # of those, how many gave up on each input (a step may give up on two)
    timed_out_by: Annotated[dict[TimeoutKind, NonNegInt], Field(max_length=3)] = Field(default_factory=dict)


class EpisodeResult(Message):
    """How an episode ended. The sim, which sees the ground truth, adds its verdict (success, SPL, soft SPL,
    distance to goal); a real robot's bridge cannot know them and leaves them out."""

    kind: ClassVar[str] = "result"
    episode_id: EpisodeId
    house: str
    goal_category: Label
    success: bool | None
    spl: Fraction | None
    soft_spl: Fraction | None
    dtg_m: Annotated[float, Field(ge=0.0)] | None
    geodesic_start_m: Annotated[float, Field(ge=0.0)] | None
    steps: NonNegInt
    path_length_m: Annotated[float, Field(ge=0.0)]
    end_reason: Literal["stop", "max_steps", "aborted"]


ROBOT_WORLD = "robot"  # the world an episode request names to run on a real robot (services/ros2)


class EpisodeRequest(Message):
    """Asks the robot (the sim, or a real robot's bridge) to start an episode: a Zenoh query on
    `lfg/<robot>/sim/episode`. The sim picks the goal from its episode; a real robot is told it."""

    kind: ClassVar[str] = "episode_request"
    world: Annotated[str, Field(pattern=r"^[a-z][a-z0-9_-]{0,31}$")]  # a row of the sim's world table, or "robot"
    seed: Annotated[int, Field(ge=0, le=2**31 - 1)]
    house: Annotated[str, Field(max_length=4096)] | None = None
    episode_index: NonNegInt = 0
    max_steps: Annotated[int, Field(ge=1, le=100_000)] = 500
    goal_category: Label | None = None


class EpisodeStarted(Message):
    kind: ClassVar[str] = "episode_started"
    episode_id: EpisodeId
    house: str
    goal_category: Label
    geodesic_start_m: Annotated[float, Field(ge=0.0)] | None  # None on a real robot: nobody knows it


class LlmUsageQuery(Message):
    """Asked of the LLM service on ``lfg/<robot>/llm/usage``: what did this episode cost?"""

    kind: ClassVar[str] = "llm_usage_query"
    episode_id: EpisodeId


class LlmUsage(Message):
    """Requests and tokens the LLM service spent on one episode's cluster sets so far, cancelled ones
    included up to the requests that had finished."""

    kind: ClassVar[str] = "llm_usage"
    episode_id: EpisodeId
    requests: NonNegInt = 0
    tokens: NonNegInt = 0  # prompt and completion
    prompt_tokens: NonNegInt = 0
    sets_scored: NonNegInt = 0  # answered by the model (scored or not)
    sets_cached: NonNegInt = 0  # answered from the cache
    sets_cancelled: NonNegInt = 0


MESSAGE_TYPES: dict[str, type[Message]] = {
    cls.kind: cls
    for cls in (Frame, Segmentation, Task, Detections, MapGrid, MapSnapshot, Frontiers, Clusters, GoalSighting, Scores,
                ActionCommand, Subgoal, EpisodeStatus, EpisodeResult, EpisodeRequest, EpisodeStarted,
                LlmUsageQuery, LlmUsage)
}


def stream_types() -> dict:
    """The message type each stream carries: one table, so a service cannot decode with the wrong type."""
    from shared.keys import Stream

    return {
        Stream.FRAME: Frame, Stream.SEGMENTATION: Segmentation, Stream.TASK: Task, Stream.DETECTIONS: Detections,
        Stream.MAP_GRID: MapGrid,
        Stream.MAP_SNAPSHOT: MapSnapshot, Stream.FRONTIERS: Frontiers, Stream.CLUSTERS: Clusters,
        Stream.GOAL_SIGHTING: GoalSighting, Stream.SCORES: Scores, Stream.ACTION: ActionCommand,
        Stream.SUBGOAL: Subgoal, Stream.STATUS: EpisodeStatus, Stream.RESULT: EpisodeResult,
    }
