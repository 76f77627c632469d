"""Object instances, the semantic grid and object clusters (services/mapping/instances.py, clusters.py)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from services.mapping.clusters import Cluster, ClusteringError, cluster_instances, describe
from services.mapping.instances import (
    NO_LABEL,
    InstanceMap,
    InvalidDetectionError,
    ObjectInstance,
    SemanticGrid,
    UnknownLabelError,
)
from shared.geometry import GridSpec


def instance(instance_id: int, label: str, x_m: float, y_m: float) -> ObjectInstance:
    return ObjectInstance(instance_id, label, x_m, y_m, sightings=1, last_seen_step=0, max_confidence=1.0)


# --- instances -----------------------------------------------------------------------------------


def test_repeated_sightings_merge_into_one_instance_at_the_mean_position() -> None:
    objects = InstanceMap(merge_radius_m=0.6)
    objects.update([("toilet", 1.0, 2.0, 0.6)], step=3)
    objects.update([("toilet", 1.3, 2.0, 0.9)], step=5)
    objects.update([("toilet", 1.2, 2.3, 0.7)], step=4)
    (toilet,) = objects.instances()
    assert toilet.id == 1 and toilet.label == "toilet"
    assert (toilet.x_m, toilet.y_m) == pytest.approx((3.5 / 3, 6.3 / 3))
    assert toilet.sightings == 3
    assert toilet.last_seen_step == 5
    assert toilet.max_confidence == pytest.approx(0.9)


def test_detection_beyond_merge_radius_starts_a_new_instance() -> None:
    objects = InstanceMap(merge_radius_m=0.6)
    assigned = objects.update([("chair", 0.0, 0.0, 1.0), ("chair", 0.7, 0.0, 1.0), ("chair", 0.65, 0.1, 1.0)], 0)
    assert assigned == [1, 2, 2]
    assert [inst.sightings for inst in objects.of_label("chair")] == [1, 2]


def test_detection_joins_the_nearest_instance_of_its_label_only() -> None:
    objects = InstanceMap(merge_radius_m=1.0)
    objects.update([("sink", 0.0, 0.0, 1.0), ("sink", 1.5, 0.0, 1.0), ("bed", 0.9, 0.0, 1.0)], 0)
    assigned = objects.update([("sink", 0.9, 0.0, 1.0), ("bed", 0.2, 0.0, 1.0)], 1)
    assert assigned == [2, 3]  # the sink at 1.5 m is nearer than the one at 0 m; a bed never joins a sink
    assert [inst.id for inst in objects.instances()] == [1, 2, 3]
    assert [inst.label for inst in objects.instances()] == ["sink", "sink", "bed"]
    assert objects.of_label("sofa") == []
    assert objects.labels() == ["bed", "sink"]


def test_instance_ids_keep_increasing_across_labels_and_growth() -> None:
    objects = InstanceMap(merge_radius_m=0.5)
    rng = np.random.default_rng(3)
    labels = ["chair", "table", "plant"]
    for step in range(10):
        objects.update([(labels[(step + k) % 3], float(10 * step + k), 0.0, 0.5) for k in range(5)], step)
    assert len(objects) == 50
    assert [inst.id for inst in objects.instances()] == list(range(1, 51))
    x_before = [inst.x_m for inst in objects.instances()]
    jitter = rng.uniform(-0.2, 0.2, size=50)
    objects.update([(inst.label, inst.x_m + j, inst.y_m, 0.5) for inst, j in zip(objects.instances(), jitter)], 10)
    assert len(objects) == 50
    np.testing.assert_allclose([inst.x_m for inst in objects.instances()], np.array(x_before) + jitter / 2)


def test_bad_detection_is_rejected_and_leaves_the_map_unchanged() -> None:
    objects = InstanceMap()
    for bad in [("", 0.0, 0.0, 0.5), ("tv", float("nan"), 0.0, 0.5), ("tv", 0.0, 0.0, 1.5), ("tv", 0.0)]:
        with pytest.raises(InvalidDetectionError):
            objects.update([("tv", 5.0, 5.0, 0.5), bad], step=0)  # type: ignore[list-item]
    assert len(objects) == 0


def test_semantic_grid_stamps_a_disk_of_the_label() -> None:
    spec = GridSpec(origin_x_m=0.0, origin_y_m=0.0, cell_m=0.1, rows=40, cols=40)
    grid = SemanticGrid(spec, ["bed", "toilet"])
    assert np.all(grid.cells == NO_LABEL) and grid.cells.dtype == np.int16
    grid.stamp("toilet", 2.05, 1.05, radius_m=0.305)
    toilet = grid.mask_of("toilet")
    rows, cols = np.nonzero(toilet)
    x, y = spec.cell_to_world(rows, cols)
    assert np.all((x - 2.05) ** 2 + (y - 1.05) ** 2 <= 0.305**2)
    assert toilet.sum() == 29  # cell centres within 3 cells of a cell centre
    assert grid.cells[10, 20] == grid.label_index("toilet") == 1
    grid.stamp("bed", 2.05, 1.05, radius_m=0.0)  # below one cell: still the containing cell
    assert grid.cells[10, 20] == 0 and grid.mask_of("toilet").sum() == 28


def test_semantic_grid_ignores_cells_off_the_grid_and_rejects_unknown_labels() -> None:
    spec = GridSpec(origin_x_m=0.0, origin_y_m=0.0, cell_m=0.1, rows=10, cols=10)
    grid = SemanticGrid(spec, ["sofa"])
    grid.stamp("sofa", -0.05, -0.05, radius_m=0.25)  # centred just off the corner
    assert 0 < grid.mask_of("sofa").sum() < 10
    assert grid.cells[0, 0] == 0
    with pytest.raises(UnknownLabelError):
        grid.stamp("oven", 0.5, 0.5, radius_m=0.2)


# --- clusters ------------------------------------------------------------------------------------


def test_two_groups_ten_metres_apart_give_two_clusters() -> None:
    kitchen = [instance(1, "sink", 0.0, 0.0), instance(2, "refrigerator", 1.0, 0.5), instance(3, "oven", 0.5, 1.0)]
    bathroom = [instance(4, "toilet", 10.0, 0.0), instance(5, "sink", 10.5, 1.0)]
    clusters = cluster_instances(kitchen + bathroom)
    assert [c.id for c in clusters] == [0, 1]
    assert clusters[0].instance_ids == (1, 2, 3)
    assert clusters[1].instance_ids == (4, 5)
    assert clusters[0].center_xy == pytest.approx((0.5, 0.5))
    assert clusters[1].center_xy == pytest.approx((10.25, 0.5))


def test_points_three_metres_apart_give_one_cluster() -> None:
    clusters = cluster_instances([instance(1, "bed", 0.0, 0.0), instance(2, "lamp", 3.0, 0.0)])
    assert len(clusters) == 1
    assert clusters[0].instance_ids == (1, 2)


def test_labels_are_deduplicated_and_sorted_and_key_joins_them() -> None:
    members = [instance(1, "sink", 0, 0), instance(2, "microwave", 1, 0), instance(3, "sink", 0, 1),
               instance(4, "refrigerator", 1, 1)]  # fmt: skip
    (cluster,) = cluster_instances(members)
    assert cluster.labels == ("microwave", "refrigerator", "sink")
    assert cluster.key == "microwave, refrigerator, sink"
    assert describe(cluster) == cluster.key


def test_key_and_clusters_do_not_depend_on_instance_order() -> None:
    members = [instance(i + 1, label, x, y) for i, (label, x, y) in enumerate(
        [("sofa", 0.0, 0.0), ("tv", 2.0, 1.0), ("bed", 12.0, 0.0), ("chair", 3.0, 9.0), ("plant", 12.5, 2.0)]
    )]  # fmt: skip
    reference = cluster_instances(members)
    for permutation in itertools.permutations(members):
        assert cluster_instances(list(permutation)) == reference
    assert [c.key for c in reference] == ["sofa, tv", "chair", "bed, plant"]


def test_complete_linkage_respects_the_threshold_where_single_linkage_chains() -> None:
    hallway = [instance(i + 1, "chair", 4.0 * i, 0.0) for i in range(6)]  # 4 m apart, 20 m end to end
    complete = cluster_instances(hallway, threshold_m=6.0)
    for cluster in complete:
        xs = [hallway[i - 1].x_m for i in cluster.instance_ids]
        assert max(xs) - min(xs) <= 6.0
    assert len(complete) >= 3  # 20 m cannot be covered by fewer clusters of diameter <= 6 m
    assert len(cluster_instances(hallway, threshold_m=6.0, linkage="single")) == 1


def test_threshold_separates_just_above_and_joins_just_below() -> None:
    pair = [instance(1, "bed", 0.0, 0.0), instance(2, "desk", 0.0, 6.0)]
    assert len(cluster_instances(pair, threshold_m=6.01)) == 1
    assert len(cluster_instances(pair, threshold_m=5.99)) == 2


def test_one_instance_gives_one_cluster_and_none_give_none() -> None:
    assert cluster_instances([]) == []
    (only,) = cluster_instances([instance(7, "toilet", 2.0, -1.0)])
    assert only == Cluster(id=0, labels=("toilet",), center_xy=(2.0, -1.0), instance_ids=(7,))


def test_bad_clustering_parameters_are_rejected() -> None:
    members = [instance(1, "bed", 0.0, 0.0)]
    with pytest.raises(ClusteringError):
        cluster_instances(members, threshold_m=0.0)
    with pytest.raises(ClusteringError):
        cluster_instances(members, linkage="kmeans")


def test_instances_from_the_map_cluster_per_section_of_the_house() -> None:
    objects = InstanceMap()
    objects.update([("sink", 0.0, 0.0, 0.9), ("toilet", 1.0, 0.0, 0.9), ("sink", 0.1, 0.1, 0.8)], step=0)
    objects.update([("sofa", 9.0, 0.0, 0.9), ("tv", 10.0, 1.0, 0.9)], step=1)
    keys = [c.key for c in cluster_instances(objects.instances())]
    assert keys == ["sink, toilet", "sofa, tv"]
