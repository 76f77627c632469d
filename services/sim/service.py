"""Sim shell: the simulated robot. Frames out, actions in; the ground truth stays here.

An episode starts with a query on `lfg/<robot>/sim/episode` (an EpisodeRequest). In lockstep mode
frame t+1 is rendered only after the action answering frame t arrives (a lost action makes the
frame go out again after a timeout); in realtime mode a frame goes out at a fixed rate and the
newest action received since the last tick is applied. Only this service knows where the goal
objects are; it publishes the verdict (success, SPL, ...) when the episode ends.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from fastapi import APIRouter
from prometheus_client import Counter, Histogram

from services.sim.episodes import (
    EpisodeTruth,
    check_episode,
    generate_episode,
    soft_spl,
    spl,
)
from services.sim.house import EpisodeSpec
from services.sim.motion import step_pose
from services.sim.render import Renderer
from services.sim.world import World
from services.sim.worlds import WorldRequestError, load_world, seeded
from shared.actions import Action
from shared.config import SimSettings
from shared.files import write_whole
from shared.geometry import Pose2D
from shared.keys import EPISODE_CONTROL, Stream
from shared.messages import (
    ActionCommand,
    CameraInfo,
    DecodeError,
    EpisodeRequest,
    EpisodeResult,
    EpisodeStarted,
    Frame,
    Segmentation,
    Task,
    WirePose,
)
from shared.runner import ServiceContext, ServiceShell

log = logging.getLogger(__name__)

WORLD_CACHE_SIZE = 4


class EpisodeRequestError(DecodeError):
    """A well-formed request the sim cannot serve (unknown house, no valid episode)."""

    def __init__(self, detail: str) -> None:
        super().__init__("bad_request", detail)


def episode_seed(seed: int, episode_index: int) -> int:
    """A stable per-episode seed (not Python's salted hash) so the same seed gives the same episode."""
    digest = hashlib.blake2b(f"{seed}/{episode_index}".encode(), digest_size=4).digest()
    return int.from_bytes(digest, "little")


@dataclass
class RunningEpisode:
    episode_id: str
    house: str
    spec: EpisodeSpec
    world: World
    renderer: Renderer
    truth: EpisodeTruth
    max_steps: int
    pose: Pose2D
    geodesic_start_m: float
    frame_id: int = 0
    step: int = 0
    path_length_m: float = 0.0
    collisions: int = 0
    frame_sent_s: float = 0.0
    resends: int = 0
    pending_action: ActionCommand | None = None
    last_action_s: float = 0.0  # realtime: when an action last came
    halted: bool = False  # realtime: no action within the timeout, the robot holds still
    request: EpisodeRequest | None = None  # what started it: a restarted sim rebuilds the episode from it


class SimService(ServiceShell):
    name = "sim"

    def __init__(self, settings: SimSettings) -> None:
        self.settings = settings
        self.camera = settings.camera()
        self.house_folders = settings.house_folders()
        self.tick_interval_s = 1.0 / settings.realtime_rate_hz if settings.mode == "realtime" else 0.05
        self.worlds: OrderedDict[tuple, tuple[str, World, list[EpisodeSpec]]] = OrderedDict()
        self.episode: RunningEpisode | None = None
        self.results: list[dict[str, Any]] = []
        self.render_s_total = 0.0
        self.frames_sent = 0

    def setup(self, ctx: ServiceContext) -> None:
        self.ctx = ctx
        r = ctx.registry
        self.steps_total = Counter("lfg_sim_steps_total", "Actions applied", ["action"], registry=r)
        self.ignored_actions = Counter("lfg_sim_ignored_actions_total", "Actions not applied", ["reason"], registry=r)
        self.resends_total = Counter("lfg_sim_frame_resends_total", "Lockstep frames sent again", registry=r)
        self.halts_total = Counter("lfg_sim_halts_total", "Realtime: times no action came within the timeout "
                                   "and the robot held still until one came", registry=r)
        self.episodes_total = Counter("lfg_sim_episodes_total", "Episodes ended", ["end_reason"], registry=r)
        self.render_seconds = Histogram("lfg_sim_render_seconds", "Render time per frame", registry=r)
        ctx.subscribe(Stream.ACTION, self.on_action)
        ctx.queryable(EPISODE_CONTROL, EpisodeRequest, self.on_episode_request)
        router = APIRouter()
        router.add_api_route("/episode", self.episode_summary, methods=["GET"])
        router.add_api_route("/results", lambda: self.results[-100:], methods=["GET"])
        ctx.add_routes(router)
        self.resumed = Counter("lfg_sim_episodes_resumed_total", "Episodes taken up again after a restart", registry=r)
        self._resume()

    # ------------------------------------------------------------------ worlds and episodes

    def _confined(self, house: str | None) -> None:
        """A bus client may name only house files inside LFG_SIM_HOUSE_DIRS: nothing else is opened, and whether
        a path outside exists is not told."""
        path = Path(house or "").resolve()
        if not any(path.is_relative_to(folder) for folder in self.house_folders):
            raise EpisodeRequestError(f"house file {house} is outside LFG_SIM_HOUSE_DIRS "
                                      f"({', '.join(map(str, self.house_folders))})")

    def _load_world(self, request: EpisodeRequest) -> tuple[str, World, list[EpisodeSpec]]:
        if request.world == "file":
            self._confined(request.house)
        key = (request.world, request.house, request.seed if seeded(request.world) else None)
        if key in self.worlds:
            self.worlds.move_to_end(key)
            return self.worlds[key]
        try:
            loaded = load_world(request.world, request.house, request.seed, self.settings.gibson_dir)
        except WorldRequestError as exc:
            raise EpisodeRequestError(str(exc)) from None
        self.worlds[key] = loaded
        if len(self.worlds) > WORLD_CACHE_SIZE:
            self.worlds.popitem(last=False)
        return loaded

    def on_episode_request(self, request: EpisodeRequest) -> EpisodeStarted:
        if request.goal_category is not None:
            raise EpisodeRequestError("the sim's episodes choose their own goal: leave goal_category out (it is "
                                      "for a real robot)")
        house_name, world, spec, base_id = self._episode_of(request)
        if self.episode is not None:
            self._finish("aborted")
        # a run token keeps episode ids unique on the bus when the same episode is run twice
        self._begin(request, house_name, world, spec, f"{base_id}~{os.urandom(3).hex()}")
        self._send_frame()
        ep = self.episode
        return EpisodeStarted(robot_id=self.ctx.robot_id, seq=0, stamp_s=time.time(), episode_id=ep.episode_id,
                              house=house_name, goal_category=spec.object_category,
                              geodesic_start_m=ep.geodesic_start_m)

    def _episode_of(self, request: EpisodeRequest) -> tuple[str, World, EpisodeSpec, str]:
        try:
            house_name, world, episodes = self._load_world(request)
            base_id = f"{house_name}-s{request.seed}-e{request.episode_index}"
            if episodes and not seeded(request.world):
                if request.episode_index >= len(episodes):
                    raise EpisodeRequestError(f"{house_name} has {len(episodes)} episodes, asked for index "
                                              f"{request.episode_index}")
                spec = episodes[request.episode_index]
                base_id = f"{house_name}-{spec.episode_id}"
            else:
                spec = generate_episode(world, seed=episode_seed(request.seed, request.episode_index),
                                        episode_id=base_id, min_geodesic_m=self.settings.episode_min_geodesic_m,
                                        max_geodesic_m=self.settings.episode_max_geodesic_m, camera=self.camera)
            check_episode(world, spec, camera=self.camera)
        except EpisodeRequestError:
            raise
        except (ValueError, OSError) as exc:
            raise EpisodeRequestError(str(exc)) from exc
        return house_name, world, spec, base_id

    def _begin(self, request: EpisodeRequest, house_name: str, world: World, spec: EpisodeSpec,
               episode_id: str) -> None:
        truth = EpisodeTruth.build(world, spec.object_category, camera=self.camera)
        pose = Pose2D(spec.start[0], spec.start[1], spec.heading_rad)
        self.episode = RunningEpisode(episode_id=episode_id, house=house_name, spec=spec, world=world,
                                      renderer=Renderer(world, self.camera), truth=truth,
                                      max_steps=request.max_steps, pose=pose,
                                      geodesic_start_m=truth.geodesic_to_goal(pose), request=request,
                                      last_action_s=time.monotonic())
        log.info("episode start", extra={"episode_id": episode_id, "goal": spec.object_category,
                                         "geodesic_start_m": round(self.episode.geodesic_start_m, 3)})
        self.ctx.publish(Stream.TASK, Task, episode_id=episode_id, goal_category=spec.object_category,
                         max_steps=request.max_steps)

    # ------------------------------------------------------------------ surviving a restart

    def _save(self) -> None:
        """The running episode's state, written whole (a crash leaves the old file or the new, never half)."""
        ep, path = self.episode, self.settings.state_path
        if path is None or ep is None:
            return
        state = {"request": ep.request.model_dump(mode="json"), "episode_id": ep.episode_id,
                 "pose": [ep.pose.x_m, ep.pose.y_m, ep.pose.yaw_rad], "frame_id": ep.frame_id, "step": ep.step,
                 "path_length_m": ep.path_length_m, "collisions": ep.collisions,
                 "geodesic_start_m": ep.geodesic_start_m}
        write_whole(path, json.dumps(state).encode())

    def _resume(self) -> None:
        """At start: go on with the episode a sim before this one left running (LFG_SIM_STATE_PATH)."""
        path = self.settings.state_path
        if path is None or not path.is_file():
            return
        try:
            saved = json.loads(path.read_text())
            request = EpisodeRequest.model_validate(saved["request"])
            house_name, world, spec, _ = self._episode_of(request)
            self._begin(request, house_name, world, spec, str(saved["episode_id"]))
            ep = self.episode
            ep.pose = Pose2D(*map(float, saved["pose"]))
            ep.step, ep.collisions = int(saved["step"]), int(saved["collisions"])
            ep.path_length_m, ep.geodesic_start_m = float(saved["path_length_m"]), float(saved["geodesic_start_m"])
            ep.frame_id = int(saved["frame_id"]) + 1  # a new frame: the one before may have been answered already
        except (OSError, ValueError, KeyError, TypeError, EpisodeRequestError) as exc:
            log.warning("saved episode not resumed", extra={"path": str(path), "detail": str(exc)[:300]})
            self.episode = None
            path.unlink(missing_ok=True)
            return
        self.resumed.inc()
        log.info("episode resumed", extra={"episode_id": ep.episode_id, "step": ep.step})
        self._send_frame()

    # ------------------------------------------------------------------ stepping

    def _send_frame(self) -> None:
        ep = self.episode
        started = time.perf_counter()
        frame = ep.renderer.render(ep.pose)
        elapsed = time.perf_counter() - started
        self.render_seconds.observe(elapsed)
        self.render_s_total += elapsed
        visible = np.flatnonzero(np.bincount(frame.semantic.ravel()))  # ids are >= 0; np.unique sorts: slower
        labels = {int(i): ep.world.instances[int(i)].category for i in visible if i > 0}
        camera = CameraInfo.of(self.camera)
        # the sim is also the robot's segmentation node, an exact one: its segmentation goes first, so the
        # semantic detector seldom waits for it
        self.ctx.publish(Stream.SEGMENTATION, Segmentation, episode_id=ep.episode_id, frame_id=ep.frame_id,
                         camera=camera, instance_ids=frame.semantic, labels=labels)
        self.ctx.publish(Stream.FRAME, Frame, episode_id=ep.episode_id, frame_id=ep.frame_id, step=ep.step,
                         pose=WirePose.of(ep.pose), camera=camera, rgb=frame.rgb, depth=frame.depth)
        ep.frame_sent_s = time.monotonic()
        self.frames_sent += 1
        self._save()

    def on_action(self, command: ActionCommand) -> None:
        ep = self.episode
        if ep is None or command.episode_id != ep.episode_id:
            self.ignored_actions.labels("other_episode").inc()
            return
        if self.settings.mode == "realtime":
            ep.pending_action = command
            return
        if command.frame_id != ep.frame_id:
            self.ignored_actions.labels("stale_frame").inc()
            return
        self._apply(command.action)
        if self.episode is ep:
            ep.frame_id += 1
            ep.resends = 0
            self._send_frame()

    def _apply(self, action: Action) -> None:
        ep = self.episode
        self.steps_total.labels(action.name).inc()
        if action == Action.STOP:
            ep.step += 1
            self._finish("stop")
            return
        new_pose, collided = step_pose(ep.world, ep.pose, action, self.settings.forward_step_m,
                                       self.settings.turn_deg)
        ep.path_length_m += ep.pose.distance_to(new_pose)
        ep.collisions += int(collided)
        ep.pose = new_pose
        ep.step += 1
        if ep.step >= ep.max_steps:
            self._finish("max_steps")

    def expected_inputs(self) -> dict[Stream, float]:
        """While an episode runs the planner answers every frame."""
        return {Stream.ACTION: self.settings.action_timeout_s} if self.episode is not None else {}

    def tick(self, now_s: float) -> None:
        ep = self.episode
        if ep is None:
            return
        if self.settings.mode == "realtime":
            # an action moves the robot once: with none coming it stands still (a real base at zero velocity)
            if ep.pending_action is not None:
                action, ep.pending_action = ep.pending_action.action, None
                ep.last_action_s, ep.halted = now_s, False
                self._apply(action)
            elif not ep.halted and now_s - ep.last_action_s > self.settings.action_timeout_s:
                ep.halted = True
                self.halts_total.inc()
                log.warning("no action came: the robot holds still", extra={"episode_id": ep.episode_id})
            if self.episode is ep:
                ep.frame_id += 1
                self._send_frame()
        elif now_s - ep.frame_sent_s > self.settings.action_timeout_s:
            if ep.resends >= self.settings.max_resends:
                log.error("no action came: episode given up", extra={"episode_id": ep.episode_id})
                self._finish("aborted")
                return
            ep.resends += 1
            self.resends_total.inc()
            self._send_frame()

    def _finish(self, end_reason: str) -> None:
        ep = self.episode
        self.episode = None
        if self.settings.state_path is not None:
            self.settings.state_path.unlink(missing_ok=True)
        success = end_reason == "stop" and ep.truth.is_success(ep.pose)
        dtg = ep.truth.geodesic_to_goal(ep.pose)
        dtg = dtg if math.isfinite(dtg) else ep.geodesic_start_m
        result = {
            "episode_id": ep.episode_id, "house": ep.house, "goal_category": ep.spec.object_category,
            "success": bool(success), "spl": spl(success, ep.geodesic_start_m, ep.path_length_m),
            "soft_spl": soft_spl(dtg, ep.geodesic_start_m, ep.geodesic_start_m, ep.path_length_m),
            "dtg_m": float(dtg), "geodesic_start_m": float(ep.geodesic_start_m), "steps": ep.step,
            "path_length_m": float(ep.path_length_m), "end_reason": end_reason,
        }
        self.episodes_total.labels(end_reason).inc()
        self.results.append({**result, "collisions": ep.collisions})
        log.info("episode end", extra=result)
        self.ctx.publish(Stream.RESULT, EpisodeResult, **result)

    def episode_summary(self) -> dict[str, Any]:
        """What a person may see of the running episode: no goal positions (they are ground truth)."""
        ep = self.episode
        if ep is None:
            return {"running": False}
        return {"running": True, "episode_id": ep.episode_id, "house": ep.house, "goal": ep.spec.object_category,
                "step": ep.step, "frame_id": ep.frame_id, "pose": WirePose.of(ep.pose).model_dump(),
                "halted": ep.halted,
                "path_length_m": round(ep.path_length_m, 3), "collisions": ep.collisions}

    def state(self) -> dict[str, Any]:
        return {"service": self.name, "mode": self.settings.mode, "episode": self.episode_summary(),
                "episodes_done": len(self.results), "frames_sent": self.frames_sent,
                "render_ms_mean": round(1000 * self.render_s_total / max(1, self.frames_sent), 3),
                "last_result": self.results[-1] if self.results else None}
