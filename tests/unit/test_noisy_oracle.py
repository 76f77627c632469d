"""Scorers of known quality (lab/oracle.py): the truth mixed with noise to a chosen score AUC."""

from __future__ import annotations

import numpy as np
import pytest

from lab.eval.jobs import EvalError, parse_methods
from lab.eval.stats import ranking_auc
from lab.oracle import noisy_oracle_scores


def _clusters(n: int = 4000, share: float = 0.3, seed: int = 1) -> tuple[np.ndarray, list[str]]:
    truth = (np.random.default_rng(seed).random(n) < share).astype(float)
    return truth, [f"cluster-{i}" for i in range(n)]


@pytest.mark.parametrize("target", [0.2, 0.6, 0.7, 0.8, 0.9])
def test_the_noise_is_mixed_to_the_score_auc_asked_for(target):
    truth, keys = _clusters()
    pos = noisy_oracle_scores(truth, keys, "bed", target)
    assert ranking_auc(truth, pos) == pytest.approx(target, abs=0.03)
    assert np.all((pos >= 0) & (pos <= 1))


def test_a_cluster_keeps_its_draw_and_another_seed_or_goal_draws_anew():
    truth, keys = _clusters(50)
    first = noisy_oracle_scores(truth, keys, "bed", 0.7)
    assert np.array_equal(first, noisy_oracle_scores(truth, keys, "bed", 0.7))
    assert np.array_equal(first[::-1], noisy_oracle_scores(truth[::-1], keys[::-1], "bed", 0.7))  # order-free
    assert not np.allclose(first, noisy_oracle_scores(truth, keys, "bed", 0.7, seed=1))
    assert not np.allclose(first, noisy_oracle_scores(truth, keys, "toilet", 0.7))


def test_half_is_noise_alone_and_the_ends_are_refused():
    truth, keys = _clusters()
    assert ranking_auc(truth, noisy_oracle_scores(truth, keys, "bed", 0.5)) == pytest.approx(0.5, abs=0.03)
    for target in (0.0, 1.0, 1.5):
        with pytest.raises(ValueError, match="strictly between 0 and 1"):
            noisy_oracle_scores(truth, keys, "bed", target)


def test_noisy_oracles_and_the_anti_oracle_are_methods_that_compose_with_a_threshold():
    noisy, anti, both, truth = parse_methods("oracle@auc0.7,anti-oracle,oracle@auc0.8@6m,oracle")
    assert (noisy.name, noisy.target_auc, noisy.cluster_threshold_m) == ("oracle", 0.7, None)
    assert (anti.name, anti.target_auc) == ("anti-oracle", 0.2)
    assert (both.target_auc, both.cluster_threshold_m) == (0.8, 6.0)
    assert truth.target_auc is None
    with pytest.raises(EvalError, match="only the oracle takes a score AUC"):
        parse_methods("lfg@auc0.7")
    with pytest.raises(EvalError, match="strictly between 0 and 1"):
        parse_methods("oracle@auc1.0")
