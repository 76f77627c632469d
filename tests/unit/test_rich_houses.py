"""Rich houses (docs/simulator.md, "Rich houses"): real-home statistics (about 10 rooms and 100 objects, many
categories per room, each goal category in 1 to 3 rooms), rooms recognisable from their contents, the world row
`rich`, and the procedural houses left as they were."""

from __future__ import annotations

import hashlib
import math
import time
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
import pytest

from lab.eval.jobs import episode_jobs
from services.sim.generator import GOAL_CATEGORIES, generate_house
from services.sim.generator.rich import RICH_PARAMS, generate_rich_house
from services.sim.house import House, house_to_dict
from services.sim.worlds import load_world, seeded

SEEDS = range(20)
TRAIN_SEEDS = range(100, 140)


@pytest.fixture(scope="module")
def built() -> tuple[list[House], list[float]]:
    houses, seconds = [], []
    for seed in SEEDS:
        start = time.perf_counter()
        houses.append(generate_rich_house(seed))
        seconds.append(time.perf_counter() - start)
    return houses, seconds


@pytest.fixture(scope="module")
def houses(built) -> list[House]:
    return built[0]


def room_contents(houses: list[House]) -> list[tuple[str, frozenset[str]]]:
    """(room type, the set of categories in it) of every room."""
    return [(room.type, frozenset(o.category for o in house.objects if o.room == room.id))
            for house in houses for room in house.rooms]


def test_a_house_has_about_ten_rooms_and_a_hundred_objects(houses):
    lo, hi = RICH_PARAMS.room_count_range
    assert (lo, hi) == (9, 11)
    assert all(lo <= len(h.rooms) <= hi for h in houses)
    counts = [len(h.objects) for h in houses]
    assert 80 <= np.mean(counts) <= 120, counts  # 100 measured (98 over seeds 0-99)
    assert min(counts) >= 60


def test_rooms_hold_many_distinct_categories(houses):
    distinct = [len(cats) for _, cats in room_contents(houses)]
    assert np.mean(distinct) >= 6  # 7.7 measured
    per_type = defaultdict(list)
    for room_type, cats in room_contents(houses):
        per_type[room_type].append(len(cats))
    for room_type in ("kitchen", "living room"):
        assert np.mean(per_type[room_type]) >= 8, room_type  # 10 to 12 measured
    assert np.mean([len(h.categories()) for h in houses]) >= 40  # 54 measured


def test_each_goal_category_is_in_one_to_three_rooms_where_present(houses):
    present = Counter()
    for house in houses:
        for category in GOAL_CATEGORIES:
            rooms = {o.room for o in house.objects if o.category == category}
            assert len(rooms) <= 3, (house.name, category)
            present[category] += bool(rooms)
    assert all(present[c] >= 0.6 * len(houses) for c in GOAL_CATEGORIES), present  # tv: 16 of 20


def test_small_items_stand_on_their_furniture(houses):
    """An item inside another object's footprint is taller than it, so the camera sees it above the host."""
    for house in houses[:5]:
        footprints = {o.id: (o.footprint().min(axis=0), o.footprint().max(axis=0)) for o in house.objects}
        for item in house.objects:
            lo, hi = footprints[item.id]
            for host in house.objects:
                if host.id == item.id or host.room != item.room:
                    continue
                host_lo, host_hi = footprints[host.id]
                if (lo >= host_lo - 1e-6).all() and (hi <= host_hi + 1e-6).all() and item.size[0] * item.size[1] < \
                        host.size[0] * host.size[1]:
                    assert item.height > host.height, (house.name, item.category, host.category)


def test_a_room_type_is_predictable_from_its_contents(houses):
    """A naive-Bayes classifier over which categories a room holds, fit on other seeds, names the room types."""
    train, test = room_contents([generate_rich_house(seed) for seed in TRAIN_SEEDS]), room_contents(houses)
    types = Counter(room_type for room_type, _ in train)
    vocabulary = sorted(set().union(*(cats for _, cats in train)))
    seen = defaultdict(Counter)
    for room_type, cats in train:
        seen[room_type].update(cats)

    def predict(cats: frozenset[str]) -> str:
        def log_likelihood(room_type: str) -> float:
            n = types[room_type]
            p = {c: (seen[room_type][c] + 1) / (n + 2) for c in vocabulary}
            return math.log(n) + sum(math.log(p[c] if c in cats else 1 - p[c]) for c in vocabulary)

        return max(types, key=log_likelihood)

    accuracy = np.mean([predict(cats) == room_type for room_type, cats in test])
    majority = Counter(room_type for room_type, _ in test).most_common(1)[0][1] / len(test)
    assert accuracy >= 0.9 and majority < 0.35  # 0.995 and 0.23 measured


def test_the_same_seed_gives_the_same_house_and_others_differ(houses):
    assert house_to_dict(generate_rich_house(7)) == house_to_dict(houses[7])
    assert len({str(house_to_dict(h)["rooms"]) for h in houses[:5]}) == 5
    assert houses[3].name == "rich-3"


def test_a_house_builds_in_well_under_a_second(built):
    assert max(built[1]) < 1.0  # 0.07 s on average and 0.14 s at most measured


def test_the_rich_world_is_made_by_its_seed():
    assert seeded("rich")
    loaded = load_world("rich", None, 3, Path("."))
    assert loaded.name == "rich-3" and loaded.episodes == []
    assert len(loaded.world.instances) == len(generate_rich_house(3).objects)
    jobs = episode_jobs("rich", 3, 5, None)
    assert [(j.house, j.seed, j.episode_index) for j in jobs] == [(None, 5, 0), (None, 6, 0), (None, 7, 0)]


def _digest(house: House) -> str:
    """The objects and rooms, at the precision the generator rounds them to."""
    text = ";".join(f"{o.category}|{o.room}|{o.center[0]:.3f},{o.center[1]:.3f}|{o.size[0]:.2f},{o.size[1]:.2f}|"
                    f"{o.yaw:.3f}|{o.height:.2f}" for o in house.objects)
    text += "#" + ";".join(f"{r.type}|" + ",".join(f"{x:.2f},{y:.2f}" for x, y in r.polygon) for r in house.rooms)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def test_the_procedural_houses_are_unchanged():
    """The committed benchmark record depends on them (recorded before the rich houses were added)."""
    house = generate_house(0)
    assert len(house.objects) == 44 and len(house.rooms) == 9
    assert dict(Counter(o.category for o in house.objects)) == {
        "armchair": 2, "bathtub": 1, "bed": 1, "bookshelf": 2, "chair": 4, "coffee table": 1, "computer": 1,
        "couch": 1, "desk": 1, "dining table": 1, "dryer": 1, "kitchen counter": 2, "lamp": 1, "laundry basket": 1,
        "microwave": 1, "nightstand": 1, "oven": 1, "potted plant": 3, "refrigerator": 1, "shower": 2, "sink": 5,
        "toilet": 3, "towel": 3, "trash can": 1, "tv": 1, "wardrobe": 1, "washing machine": 1}
    assert [r.type for r in house.rooms] == ["kitchen", "hallway", "bathroom", "laundry room", "living room",
                                             "office", "bathroom", "bedroom", "bathroom"]
    assert [_digest(generate_house(seed)) for seed in range(3)] == ["217bfaddd7258352", "767e73f350075e91",
                                                                    "48b41730f016b3ac"]
