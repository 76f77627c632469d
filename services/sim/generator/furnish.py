"""Furnishing one room of a generated house from its recipe: pieces against walls, in corners, beside or in
front of others, tables with chairs; door approaches, a central area and a robot-sized path to every door
and object stay free (checked on a 5 cm raster of the room).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from scipy import ndimage

from services.sim.generator.floorplan import TICK_M
from services.sim.generator.footprints import Box, Candidate, Placed, boxes_overlap, grow, union
from services.sim.generator.recipes import CHAIR_SIZE, FurnitureRule
from shared.geometry import wrap_angle

if TYPE_CHECKING:  # the generator imports this module; its parameters are for annotations only
    from services.sim.generator import GeneratorParams


@dataclass
class RoomFurnisher:
    """Places one room's furniture; all state lives here for the duration of one room."""

    rect: Box
    door_zones: list[Box]
    approach_points: list[tuple[float, float]]
    params: GeneratorParams
    rng: np.random.Generator
    placed: list[Placed] = field(default_factory=list)
    keep_out: list[Box] = field(default_factory=list)

    def __post_init__(self) -> None:
        x0, y0, x1, y1 = self.rect
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        # The clear central area: a fraction of each side, but leaving furniture-deep bands at the walls.
        half = [float(np.clip(min(self.params.center_clear_fraction * side / 2,
                                  side / 2 - self.params.center_clear_wall_band_m), 0.2, side / 2))
                for side in (x1 - x0, y1 - y0)]
        self.center_zone = (cx - half[0], cy - half[1], cx + half[0], cy + half[1])
        # Per-room raster (5 cm) for the robot-clearance check.
        self.xs = np.arange(x0 + TICK_M / 2, x1, TICK_M)
        self.ys = np.arange(y0 + TICK_M / 2, y1, TICK_M)
        inflate = self.params.robot_radius_m + self.params.inflation_slack_m
        self.inflate_m = inflate
        free_x = (self.xs - x0 >= inflate) & (x1 - self.xs >= inflate)
        free_y = (self.ys - y0 >= inflate) & (y1 - self.ys >= inflate)
        self.base_free = free_y[:, None] & free_x[None, :]
        self.approach_cells = [self._cell(px, py) for px, py in self.approach_points]

    # -- geometry of the walls -------------------------------------------------------------------
    def wall(self, side: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
        """(origin, along, inward normal, length, yaw) of wall side 0=S, 1=E, 2=N, 3=W (CCW order)."""
        x0, y0, x1, y1 = self.rect
        if side == 0:
            return np.array([x0, y0]), np.array([1.0, 0.0]), np.array([0.0, 1.0]), x1 - x0, 0.0
        if side == 1:
            return np.array([x1, y0]), np.array([0.0, 1.0]), np.array([-1.0, 0.0]), y1 - y0, math.pi / 2
        if side == 2:
            return np.array([x1, y1]), np.array([-1.0, 0.0]), np.array([0.0, -1.0]), x1 - x0, math.pi
        return np.array([x0, y1]), np.array([0.0, -1.0]), np.array([1.0, 0.0]), y1 - y0, -math.pi / 2

    def on_wall(self, side: int, along_m: float, width_m: float, depth_m: float, height_m: float) -> Candidate:
        origin, along, normal, _, yaw = self.wall(side)
        c = origin + along * along_m + normal * (self.params.wall_gap_m + depth_m / 2)
        return Candidate((float(c[0]), float(c[1])), width_m, depth_m, yaw, side, along_m, height_m)

    def _cell(self, x: float, y: float) -> tuple[int, int]:
        row = int(np.clip((y - self.rect[1]) // TICK_M, 0, len(self.ys) - 1))
        col = int(np.clip((x - self.rect[0]) // TICK_M, 0, len(self.xs) - 1))
        return row, col

    def _index_range(self, coords: np.ndarray, lo: float, hi: float) -> slice:
        return slice(int(np.searchsorted(coords, lo, side="left")), int(np.searchsorted(coords, hi, side="right")))

    # -- checks ----------------------------------------------------------------------------------
    def navigable(self, boxes: list[Box]) -> bool:
        """Door approaches share one robot-sized free region that comes within reach of every box."""
        free = self.base_free.copy()
        for b in boxes:
            g = grow(b, self.inflate_m)
            free[self._index_range(self.ys, g[1], g[3]), self._index_range(self.xs, g[0], g[2])] = False
        labels, _ = ndimage.label(free)
        ids = {int(labels[c]) for c in self.approach_cells}
        if len(ids) != 1 or 0 in ids:
            return False
        region = labels == ids.pop()
        reach = self.inflate_m + self.params.object_reach_m
        for b in boxes:
            g = grow(b, reach)
            rows, cols = self._index_range(self.ys, g[1], g[3]), self._index_range(self.xs, g[0], g[2])
            dx = np.maximum(np.maximum(b[0] - self.xs[cols], self.xs[cols] - b[2]), 0.0)
            dy = np.maximum(np.maximum(b[1] - self.ys[rows], self.ys[rows] - b[3]), 0.0)
            near = np.hypot(dy[:, None], dx[None, :]) <= reach  # Euclidean, not the square window
            if not (region[rows, cols] & near).any():
                return False
        return True

    def fits(self, boxes: list[Box], keep_center_clear: bool) -> bool:
        """Clear of walls, objects and zones, and the room stays navigable with the boxes added."""
        return self.clear(boxes, keep_center_clear) and self.navigable([q.box for q in self.placed] + boxes)

    def clear(self, boxes: list[Box], keep_center_clear: bool) -> bool:
        """The cheap checks: inside the room, 0.1 m from other objects, off door zones and kept areas."""
        x0, y0, x1, y1 = self.rect
        gap = self.params.wall_gap_m - 1e-6
        for b in boxes:
            if b[0] < x0 + gap or b[1] < y0 + gap or b[2] > x1 - gap or b[3] > y1 - gap:
                return False
            if any(boxes_overlap(b, q.box, self.params.object_gap_m) for q in self.placed):
                return False
            if any(boxes_overlap(b, z) for z in self.door_zones):
                return False
            if keep_center_clear and boxes_overlap(b, self.center_zone):
                return False
            if any(boxes_overlap(b, z) for z in self.keep_out):
                return False
        return True

    # -- candidates ------------------------------------------------------------------------------
    def _size(self, rule: FurnitureRule) -> tuple[float, float, float]:
        w, d, h = rule.sizes[int(self.rng.integers(len(rule.sizes)))]
        j = self.params.size_jitter_fraction
        scale = self.rng.uniform(1 - j, 1 + j, 3)
        return round(float(w * scale[0]), 2), round(float(d * scale[1]), 2), round(float(h * scale[2]), 2)

    def _random_side(self, min_length_m: float, exclude: int | None = None) -> int | None:
        lengths = np.array([self.wall(s)[3] for s in range(4)])
        ok = lengths >= min_length_m + 2 * self.params.wall_gap_m
        if exclude is not None:
            ok[exclude] = False
        if not ok.any():
            return None
        weights = np.where(ok, lengths, 0.0)
        return int(self.rng.choice(4, p=weights / weights.sum()))

    def _anchor(self, category: str | None) -> Placed | None:
        matches = [q for q in self.placed if q.category == category]
        return matches[int(self.rng.integers(len(matches)))] if matches else None

    def candidate(self, rule: FurnitureRule, attempt: int) -> Candidate | None:
        w, d, h = self._size(rule)
        if rule.sideways_ok and self.rng.random() < (0.25 if attempt < self.params.placement_attempts // 2 else 0.6):
            w, d = d, w
        gap = self.params.wall_gap_m
        placement = rule.placement
        anchor = self._anchor(rule.anchor) if rule.anchor else None
        if rule.anchor and (anchor is None or anchor.side is None):
            if rule.placement == "beside":
                return None
            placement = "wall"  # opposite/front of something that is not against a wall
        if placement == "beside":
            sign = 1.0 if self.rng.random() < 0.5 else -1.0
            along = anchor.along_m + sign * (anchor.width_m / 2 + rule.gap_m + w / 2)
            return self.on_wall(anchor.side, along, w, d, h)
        if placement == "front":
            _, _, normal, _, yaw = self.wall(anchor.side)
            c = np.array(anchor.center) + normal * (anchor.depth_m / 2 + rule.gap_m + d / 2)
            return Candidate((float(c[0]), float(c[1])), w, d, yaw + math.pi, None, 0.0, h)
        if placement == "opposite" and attempt < self.params.placement_attempts // 2:
            side = (anchor.side + 2) % 4
            length = self.wall(side)[3]
            along = length - anchor.along_m + self.rng.uniform(-0.3, 0.3)
            return self.on_wall(side, along, w, d, h)
        # "opposite" falls back to any other wall (a tv beside the couch it faces would be odd).
        side = self._random_side(w, exclude=anchor.side if placement == "opposite" else None)
        if side is None:
            return None
        length = self.wall(side)[3]
        lo, hi = gap + w / 2, length - gap - w / 2
        if placement == "corner":
            along = lo if self.rng.random() < 0.5 else hi
        else:
            along = self.rng.uniform(lo, hi)
        return self.on_wall(side, along, w, d, h)

    # -- placing ---------------------------------------------------------------------------------
    def _commit(self, category: str, cand: Candidate) -> None:
        yaw = wrap_angle(cand.yaw)
        if abs(yaw + math.pi) < 1e-9:
            yaw = math.pi  # keep the readable +pi rather than -pi
        center = (round(float(cand.center[0]), 3), round(float(cand.center[1]), 3))
        snapped = Candidate(center, cand.width_m, cand.depth_m, yaw, cand.side, cand.along_m)
        self.placed.append(Placed(category, center, cand.width_m, cand.depth_m, cand.height_m, yaw,
                                   snapped.box(), cand.side, cand.along_m))

    def scan_candidates(self, rule: FurnitureRule) -> list[Candidate]:
        """Every wall position (10 cm steps), variant and orientation, in random order.

        Random draws miss narrow feasible windows (a bed between two door zones); required pieces
        fall back to this exhaustive list.
        """
        step = self.params.scan_step_m
        gap = self.params.wall_gap_m
        found: list[Candidate] = []
        anchors = [q for q in self.placed if q.category == rule.anchor and q.side is not None]
        for w, d, h in rule.sizes:
            for ww, dd in ((w, d), (d, w)) if rule.sideways_ok else ((w, d),):
                if rule.placement == "beside":
                    for q in anchors:
                        for sign in (1.0, -1.0):
                            along = q.along_m + sign * (q.width_m / 2 + rule.gap_m + ww / 2)
                            found.append(self.on_wall(q.side, along, ww, dd, h))
                    continue
                if rule.placement == "front":
                    for q in anchors:
                        _, _, normal, _, yaw = self.wall(q.side)
                        c = np.array(q.center) + normal * (q.depth_m / 2 + rule.gap_m + dd / 2)
                        found.append(Candidate((float(c[0]), float(c[1])), ww, dd, yaw + math.pi, None, 0.0, h))
                    continue
                for side in range(4):
                    length = self.wall(side)[3]
                    lo, hi = gap + ww / 2, length - gap - ww / 2
                    if hi < lo:
                        continue
                    alongs = [lo, hi] if rule.placement == "corner" else np.arange(lo, hi + 1e-9, step)
                    found += [self.on_wall(side, float(t), ww, dd, h) for t in alongs]
        order = self.rng.permutation(len(found))
        return [found[k] for k in order]

    def place(self, rule: FurnitureRule) -> bool:
        if rule.placement == "table":
            return self.place_table(rule)
        for attempt in range(self.params.placement_attempts):
            cand = self.candidate(rule, attempt)
            if cand is None:
                continue
            if self.fits([cand.box()], rule.keep_center_clear):
                self._commit(rule.category, cand)
                return True
        if rule.probability < 1.0:
            return False
        for cand in self.scan_candidates(rule):
            if self.fits([cand.box()], rule.keep_center_clear):
                self._commit(rule.category, cand)
                return True
        return False

    def _chair_slots(self, table: Candidate) -> list[Candidate]:
        """Chairs facing the table: along both long sides first, then at the ends."""
        cw, cd, ch = CHAIR_SIZE
        tb = table.box()
        tcx, tcy = table.center
        gap = self.params.object_gap_m + 0.02
        long_x = (tb[2] - tb[0]) >= (tb[3] - tb[1])
        length = max(tb[2] - tb[0], tb[3] - tb[1])
        per_side = 2 if length >= 1.35 else 1
        offsets = [-length / 4, length / 4] if per_side == 2 else [0.0]
        slots = []
        for off in offsets:
            if long_x:
                slots.append(Candidate((tcx + off, tb[1] - gap - cd / 2), cw, cd, 0.0, None, 0.0, ch))
                slots.append(Candidate((tcx - off, tb[3] + gap + cd / 2), cw, cd, math.pi, None, 0.0, ch))
            else:
                slots.append(Candidate((tb[2] + gap + cd / 2, tcy + off), cw, cd, math.pi / 2, None, 0.0, ch))
                slots.append(Candidate((tb[0] - gap - cd / 2, tcy - off), cw, cd, -math.pi / 2, None, 0.0, ch))
        if long_x:
            slots.append(Candidate((tb[0] - gap - cd / 2, tcy), cw, cd, -math.pi / 2, None, 0.0, ch))
            slots.append(Candidate((tb[2] + gap + cd / 2, tcy), cw, cd, math.pi / 2, None, 0.0, ch))
        else:
            slots.append(Candidate((tcx, tb[1] - gap - cd / 2), cw, cd, 0.0, None, 0.0, ch))
            slots.append(Candidate((tcx, tb[3] + gap + cd / 2), cw, cd, math.pi, None, 0.0, ch))
        return slots

    def place_table(self, rule: FurnitureRule) -> bool:
        """Table with chairs in the centre and a free corridor around them, else against a wall.

        Tries the larger tables and more chairs first; the centre is drawn from the range where the
        group and its corridor fit inside the room.
        """
        x0, y0, x1, y1 = self.rect
        chairs_wanted = int(self.rng.integers(rule.chairs[0], rule.chairs[1] + 1))
        corridor = self.params.table_corridor_m
        long_yaw = 0.0 if (x1 - x0) >= (y1 - y0) else math.pi / 2
        tries_per_layout = 4
        for n_chairs in range(chairs_wanted, 1, -1):
            for w, d, h in rule.sizes:
                for yaw in (long_yaw, long_yaw + math.pi / 2 - 2 * long_yaw):
                    probe = Candidate((0.0, 0.0), w, d, yaw, None, 0.0, h)
                    chairs = self._chair_slots(probe)[:n_chairs]
                    group = union([probe.box()] + [c.box() for c in chairs])
                    lo_x, hi_x = x0 + corridor - group[0], x1 - corridor - group[2]
                    lo_y, hi_y = y0 + corridor - group[1], y1 - corridor - group[3]
                    if lo_x > hi_x or lo_y > hi_y:
                        continue
                    for _ in range(tries_per_layout):
                        cx, cy = self.rng.uniform(lo_x, hi_x), self.rng.uniform(lo_y, hi_y)
                        table = Candidate((cx, cy), w, d, yaw, None, 0.0, h)
                        placed_chairs = self._chair_slots(table)[:n_chairs]
                        boxes = [table.box()] + [c.box() for c in placed_chairs]
                        moved = (group[0] + cx, group[1] + cy, group[2] + cx, group[3] + cy)
                        if any(boxes_overlap(grow(moved, corridor), q.box) for q in self.placed):
                            continue
                        if self.fits(boxes, keep_center_clear=False):
                            self._commit(rule.category, table)
                            for c in placed_chairs:
                                self._commit("chair", c)
                            self.keep_out.append(grow(moved, corridor))
                            return True
        return self._place_table_at_wall(rule, chairs_wanted)

    def _place_table_at_wall(self, rule: FurnitureRule, chairs_wanted: int) -> bool:
        """Fallback for rooms too small for a free-standing table: against a wall, at the spot where
        the most chairs fit (a table with one chair hardly says 'dining')."""
        options = []
        for w, d, h in rule.sizes[-2:]:
            for side in range(4):
                length = self.wall(side)[3]
                lo, hi = self.params.wall_gap_m + w / 2, length - self.params.wall_gap_m - w / 2
                for along in np.arange(lo, hi + 1e-9, self.params.scan_step_m):
                    table = self.on_wall(side, float(along), w, d, h)
                    if not self.clear([table.box()], keep_center_clear=False):
                        continue
                    chairs = [c for c in self._chair_slots(table) if self.clear([c.box()], keep_center_clear=False)]
                    options.append((min(len(chairs), chairs_wanted), self.rng.random(), table, chairs))
        options.sort(key=lambda o: (-o[0], o[1]))
        for _, _, table, chairs in options[: self.params.placement_attempts]:
            if not self.fits([table.box()], keep_center_clear=False):
                continue
            self._commit(rule.category, table)
            placed_chairs = 0
            for chair in chairs:
                if placed_chairs < chairs_wanted and self.fits([chair.box()], keep_center_clear=False):
                    self._commit("chair", chair)
                    placed_chairs += 1
            return True
        return False

    def furnish(self, recipe: tuple[FurnitureRule, ...]) -> int:
        """Apply a recipe; if a required piece did not fit, refurnish the room (a few times, keep the best).

        A required piece can fail because of where an earlier one went (the office chair in front
        of a desk facing a door), so the whole room is redone rather than the piece alone.
        """
        best: tuple[int, list[Placed], list[Box]] | None = None
        for _ in range(self.params.furnish_attempts):
            self.placed, self.keep_out = [], []
            missing = self._furnish_once(recipe)
            if best is None or missing < best[0]:
                best = (missing, self.placed, self.keep_out)
            if missing == 0:
                break
        self.placed, self.keep_out = best[1], best[2]
        return best[0]

    def _furnish_once(self, recipe: tuple[FurnitureRule, ...]) -> int:
        """Apply a room recipe in order (required pieces first, so they get the best wall spots);
        returns how many required pieces could not be placed."""
        missing = 0
        alternatives: dict[str, list[FurnitureRule]] = {}
        for rule in recipe:
            if rule.one_of:
                alternatives.setdefault(rule.one_of, []).append(rule)
        chosen = {}
        for key, rules in alternatives.items():
            weights = np.array([r.probability for r in rules])
            chosen[key] = rules[int(self.rng.choice(len(rules), p=weights / weights.sum()))]
        for rule in recipe:
            if rule.one_of:
                if chosen[rule.one_of] is not rule:
                    continue
            elif self.rng.random() >= rule.probability:
                continue
            count = int(self.rng.integers(rule.count[0], rule.count[1] + 1))
            for _ in range(count):
                if not self.place(rule):
                    missing += rule.probability >= 1.0 and rule.one_of is None
                    break
        return missing
