"""Studies of the answer cache: the position profile (`lfg llm-bias`) and the reasoning audit (`lfg llm-audit`)
of services/llm/cache.py, and the label-affinity study (`lfg llm-affinity`) of lab/labelaffinity.py."""

from __future__ import annotations

import json

import pytest

from lab.cli import main
from lab.labelaffinity import affinity_study, label_affinity, recipe_placements
from services.llm.cache import AnswerCache, cache_key, position_profile, reasoning_audit


def _fill(path, answers: list[tuple[str, list, list]]) -> None:
    cache = AnswerCache(path)
    for i, (variant, pos, neg) in enumerate(answers):
        cache.put(cache_key(i=i), {"pos": pos, "neg": neg}, goal="bed", variant=variant, model="m",
                  clusters=[f"c{j}" for j in range(len(pos))])
    cache.close()


def test_profile_averages_each_place_per_variant_and_set_size_and_pools_large_sets(tmp_path):
    path = tmp_path / "llm-cache.sqlite"
    _fill(path, [("lfg", [0.0, 1.0], [0.5, 0.5]), ("lfg", [0.2, None], [0.1, 0.3]),
                 ("lfg", [0.1, 0.2, 0.3, 0.4], [0.0, 0.0, 0.0, 1.0]),  # pooled: place 3 = mean(0.3, 0.4)
                 ("no-cot", [0.5, 0.5, 0.0], [0.0, 0.0, 1.0]),
                 ("lfg", [None], [None]), ("greedy", [1.0, 0.0], [])])  # too small / no neg: left out
    profile = {(p["variant"], p["clusters"]): p for p in position_profile(path, max_clusters=3)}
    assert set(profile) == {("lfg", 2), ("lfg", 3), ("no-cot", 3)}
    two = profile["lfg", 2]
    assert two["sets"] == 2
    assert two["pos_by_place"] == [pytest.approx(0.1), pytest.approx(1.0)]  # None is a missing sample
    assert two["neg_by_place"] == [pytest.approx(0.3), pytest.approx(0.4)]
    assert profile["lfg", 3]["pos_by_place"] == [pytest.approx(0.1), pytest.approx(0.2), pytest.approx(0.35)]
    assert profile["lfg", 3]["neg_by_place"][2] == pytest.approx(0.5)


def test_llm_bias_command_reads_an_eval_folder_and_names_a_missing_cache(tmp_path, capsys):
    _fill(tmp_path / "llm-cache.sqlite", [("lfg", [0.0, 1.0], [1.0, 0.0])])
    assert main(["llm-bias", str(tmp_path)]) == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert lines == [{"variant": "lfg", "clusters": 2, "sets": 1, "pos_by_place": [0.0, 1.0],
                      "neg_by_place": [1.0, 0.0]}]
    assert main(["llm-bias", str(tmp_path / "nowhere.sqlite")]) == 2
    assert "no answer cache" in capsys.readouterr().err
    assert main(["llm-bias", str(tmp_path), "--max-clusters", "0"]) == 2
    assert "at least 1" in capsys.readouterr().err


def _fill_reasonings(path, answers: list[tuple[str, str, list[str], list[str]]]) -> None:
    cache = AnswerCache(path)
    for i, (variant, goal, clusters, reasonings) in enumerate(answers):
        cache.put(cache_key(i=i), {"pos": [0.5] * len(clusters), "neg": [0.5] * len(clusters),
                                   "reasonings": reasonings}, goal=goal, variant=variant, model="m", clusters=clusters)
    cache.close()


def test_audit_counts_reasonings_that_name_unseen_clusters_or_the_example_object(tmp_path):
    path = tmp_path / "llm-cache.sqlite"
    _fill_reasonings(path, [
        ("lfg", "bed", ["bed, chair", "sink"], [
            "positive: Cluster 1 holds a bed, so it is a bedroom.",            # fine
            "positive: Cluster 2 is a kitchen and cluster 4 a bathroom.",      # 4 of 2: unseen
            "negative: The robot is looking for a Pillow; clusters 0 and 1.",  # example object, cluster 0
        ]),
        ("lfg", "tv", ["couch, pillow"], ["positive: Cluster 1 has a pillow on a couch."]),  # the pillow was shown
        ("greedy", "pillow", ["bed"], ["positive: A pillow lies on a bed, cluster 1."]),     # the goal itself
        ("no-cot", "bed", ["bed"], []),
    ])
    audit = {line["variant"]: line for line in reasoning_audit(path, example_goal="pillow")}
    assert audit["lfg"] == {"variant": "lfg", "answers": 2, "reasonings": 4, "unseen_cluster": 2, "example_goal": 1,
                            "unseen_cluster_share": 0.5, "example_goal_share": 0.25}
    assert audit["greedy"]["example_goal"] == 0 and audit["greedy"]["unseen_cluster"] == 0
    assert audit["no-cot"]["reasonings"] == 0 and audit["no-cot"]["unseen_cluster_share"] is None


def test_llm_audit_command_prints_one_line_per_variant_and_names_a_missing_cache(tmp_path, capsys):
    _fill_reasonings(tmp_path / "llm-cache.sqlite", [("lfg", "toilet", ["sink"], ["positive: cluster 3, a pillow."])])
    assert main(["llm-audit", str(tmp_path)]) == 0
    [line] = [json.loads(text) for text in capsys.readouterr().out.splitlines()]
    assert (line["variant"], line["unseen_cluster"], line["example_goal"]) == ("lfg", 1, 1)
    assert main(["llm-audit", str(tmp_path / "nowhere.sqlite")]) == 2
    assert "lfg llm-audit: no answer cache" in capsys.readouterr().err


def _fill_sets(path, answers: list[tuple[str, str, list[str], list]]) -> None:
    cache = AnswerCache(path)
    for i, (variant, goal, clusters, pos) in enumerate(answers):
        cache.put(cache_key(i=i), {"pos": pos, "neg": [0.0] * len(pos)}, goal=goal, variant=variant, model="m",
                  clusters=clusters)
    cache.close()


def test_label_affinity_follows_the_generators_recipes_including_chairs_at_tables():
    placements = recipe_placements()
    assert label_affinity("nightstand", "bed", placements) == pytest.approx(1.0)  # only in bedrooms, as beds
    assert label_affinity("oven", "bed", placements) == 0.0
    assert label_affinity("spaceship", "bed", placements) is None
    assert "dining room" in placements["chair"]  # the table rule's chairs
    assert 0.0 < label_affinity("chair", "tv", placements) < 1.0


def test_affinity_study_separates_votes_that_follow_the_place_from_votes_that_follow_the_labels(tmp_path):
    path = tmp_path / "llm-cache.sqlite"
    _fill_sets(path, [
        # by-place always votes for the last cluster; the goal's side is first in two sets of three
        ("by-place", "bed", ["dresser, nightstand", "oven, refrigerator"], [0.0, 1.0]),
        ("by-place", "bed", ["microwave, oven", "wardrobe"], [0.0, 1.0]),
        ("by-place", "bed", ["dresser", "sink"], [0.0, 1.0]),
        # by-label votes for the goal's side wherever it is listed
        ("by-label", "bed", ["dresser", "sink"], [1.0, 0.0]),
        ("by-label", "bed", ["oven", "nightstand, spaceship"], [0.0, 1.0]),
        # left out: one cluster, one side only, an unknown label, a missing vote
        ("by-label", "bed", ["dresser"], [1.0]),
        ("by-label", "bed", ["dresser", "wardrobe"], [0.0, 1.0]),
        ("by-label", "bed", ["spaceship", "oven"], [1.0, 0.0]),
        ("by-label", "bed", ["dresser", "oven"], [None, 0.0]),
    ])
    study = {line["variant"]: line for line in affinity_study(path, resamples=200)}
    by_place, by_label = study["by-place"], study["by-label"]
    assert by_place["sets"] == 3 and by_place["goal_side_clusters"] == 3 and by_place["other_clusters"] == 3
    assert by_place["goal_side_place"] == pytest.approx(1 / 3, abs=1e-3)
    assert by_place["gap"] == pytest.approx(-1 / 3, abs=1e-3)
    assert by_place["gap_at_equal_place"] == pytest.approx(0.0)  # place explains every vote
    low, high = by_place["gap_at_equal_place_ci"]
    assert low <= 0.0 <= high
    assert by_label["sets"] == 2
    assert by_label["gap"] == pytest.approx(1.0) and by_label["gap_at_equal_place"] == pytest.approx(1.0)


def test_llm_affinity_command_reads_an_eval_folder_and_rejects_bad_settings(tmp_path, capsys):
    _fill_sets(tmp_path / "llm-cache.sqlite", [("greedy", "toilet", ["shower, towel", "oven"], [1.0, 0.0])])
    assert main(["llm-affinity", str(tmp_path), "--resamples", "50"]) == 0
    [line] = [json.loads(text) for text in capsys.readouterr().out.splitlines()]
    assert (line["variant"], line["gap"], line["gap_ci"]) == ("greedy", 1.0, [1.0, 1.0])
    assert main(["llm-affinity", str(tmp_path / "nowhere.sqlite")]) == 2
    assert "lfg llm-affinity: no answer cache" in capsys.readouterr().err
    assert main(["llm-affinity", str(tmp_path), "--threshold", "0"]) == 2
    assert "threshold must lie in" in capsys.readouterr().err
