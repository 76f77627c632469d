"""Object clusters for the language model (the paper's appendix: clusterObjects).

The paper clusters the per-class object centres agglomeratively "with a threshold of 6 meters,
which is roughly the size of one section of a standard house", and describes each cluster by its
set of labels ("sink, microwave, refrigerator").

Why complete linkage by default: with ``fcluster(criterion="distance")`` complete linkage bounds
the distance between *any* two members of a cluster by the threshold, so a cluster spans at most
about 6 m, one section of a house, as the paper intends. Single linkage only bounds the gap to
the nearest neighbour, so a chain of objects a few metres apart (chairs along a hallway, kitchen
into dining room into living room) merges a whole house into one cluster that tells the language
model nothing about where to go.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.cluster import hierarchy

from .grid import MappingInputError
from .instances import ObjectInstance

DEFAULT_CLUSTER_THRESHOLD_M = 6.0  # paper, appendix "Generating Prompts"
LINKAGE_METHODS = ("single", "complete", "average", "weighted", "centroid", "median", "ward")


class ClusteringError(MappingInputError):
    """Bad clustering parameters (threshold, linkage method)."""


@dataclass(frozen=True)
class Cluster:
    """A group of nearby object instances, described to the language model by its labels."""

    id: int
    labels: tuple[str, ...]  # sorted, unique
    center_xy: tuple[float, float]  # metres, mean of the member instances' positions
    instance_ids: tuple[int, ...]  # sorted

    @property
    def key(self) -> str:
        """Canonical content of the cluster, used to match LLM scores to clusters (docs/architecture.md,
        "Lockstep and realtime").

        Two clusters with the same label set share a key (and hence scores): to the language
        model they are indistinguishable anyway.
        """
        return ", ".join(self.labels)


def describe(cluster: Cluster) -> str:
    """The cluster as the prompt names it ("microwave, refrigerator, sink"); equal to its key so
    that the prompt, the score cache and the planner's score lookup all agree."""
    return cluster.key


def cluster_instances(
    instances: Sequence[ObjectInstance],
    threshold_m: float = DEFAULT_CLUSTER_THRESHOLD_M,
    linkage: str = "complete",
) -> list[Cluster]:
    """clusterObjects: agglomerative clustering of instance centres cut at ``threshold_m``.

    Clusters are ordered by centre (x, then y) and numbered 0..n-1; the result depends only on
    the instances, not on the order they are given in.
    """
    if not (threshold_m > 0.0 and math.isfinite(threshold_m)):
        raise ClusteringError(f"threshold_m must be positive and finite, got {threshold_m}")
    if linkage not in LINKAGE_METHODS:
        raise ClusteringError(f"linkage must be one of {LINKAGE_METHODS}, got {linkage!r}")
    members = sorted(instances, key=lambda inst: inst.id)  # ties in linkage resolve by input order
    if not members:
        return []
    xy = np.array([(inst.x_m, inst.y_m) for inst in members], dtype=np.float64)
    if not np.all(np.isfinite(xy)):
        raise ClusteringError("instance positions must be finite")
    if len(members) == 1:
        assignment = np.ones(1, dtype=np.int64)
    else:
        tree = hierarchy.linkage(xy, method=linkage, metric="euclidean")
        assignment = hierarchy.fcluster(tree, t=threshold_m, criterion="distance")

    groups: list[tuple[tuple[float, float], tuple[str, ...], tuple[int, ...]]] = []
    for group in np.unique(assignment):
        in_group = np.flatnonzero(assignment == group)
        centre = xy[in_group].mean(axis=0)
        labels = tuple(sorted({members[i].label for i in in_group}))
        ids = tuple(sorted(members[i].id for i in in_group))
        groups.append(((float(centre[0]), float(centre[1])), labels, ids))
    groups.sort(key=lambda g: (g[0], g[2]))
    return [
        Cluster(id=cluster_id, labels=labels, center_xy=centre, instance_ids=ids)
        for cluster_id, (centre, labels, ids) in enumerate(groups)
    ]
