"""Method and episode lists of `lfg eval` (lab/eval/jobs.py)."""

from __future__ import annotations

import pytest

from lab.cli import build_parser
from lab.eval.jobs import EvalError, episode_jobs, parse_methods
from lab.methods import METHODS, ORACLES


def test_methods_parse_with_thresholds_and_unknown_ones_are_refused():
    methods = parse_methods("fbe, lfg@3m,oracle@2.5m,random", cluster_threshold_m=6.0)
    assert [(m.label, m.name, m.cluster_threshold_m) for m in methods] == [
        ("fbe", "fbe", 6.0), ("lfg@3m", "lfg", 3.0), ("oracle@2.5m", "oracle", 2.5), ("random", "random", 6.0)]
    assert methods[1].env()["LFG_MAPPING_CLUSTER_THRESHOLD_M"] == "3.0"
    assert methods[1].env()["LFG_LLM_VARIANT"] == "lfg" and "llm" in methods[1].services
    assert "llm" not in methods[2].services and methods[2].env()["LFG_PLANNER_POLICY"] == "lfg"
    embedding, hybrid = parse_methods("embedding,hybrid")
    assert embedding.env()["LFG_LLM_VARIANT"] == "embedding" and "LFG_PLANNER_LOCAL_EMBEDDING" not in embedding.env()
    # hybrid: the planner's own embedding scores, the LLM behind them, and no step waits for it (as on a robot)
    assert hybrid.env()["LFG_PLANNER_LOCAL_EMBEDDING"] == "true" and hybrid.env()["LFG_LLM_VARIANT"] == "lfg"
    assert hybrid.env()["LFG_PLANNER_SCORES_WAIT_S"] == "0" and "LFG_PLANNER_SCORES_WAIT_S" not in embedding.env()
    with pytest.raises(EvalError, match="unknown method"):
        parse_methods("fbe,gpt5")
    with pytest.raises(EvalError, match="no methods"):
        parse_methods(" , ")


def test_eval_help_names_every_method_it_accepts():
    eval_parser = build_parser()._subparsers._group_actions[0].choices["eval"]
    methods_help = next(a.help for a in eval_parser._actions if a.dest == "methods")
    listed = methods_help.split(":", 1)[1].split(";", 1)[0]
    names = [name.strip() for name in listed.split(",")]
    assert names == [*METHODS, *ORACLES] and "greedy-random" in names
    assert [m.name for m in parse_methods(",".join(names))] == names


def test_episodes_are_spread_over_houses_in_a_stable_order(tmp_path):
    for name in ("Cantwell", "Adrian", "Bolton"):
        (tmp_path / f"{name}.npz").write_bytes(b"")
    jobs = episode_jobs("gibson", 7, seed=2, houses_dir=tmp_path)
    assert [(j.house, j.episode_index) for j in jobs] == [
        ("Adrian", 0), ("Bolton", 0), ("Cantwell", 0), ("Adrian", 1), ("Bolton", 1), ("Cantwell", 1), ("Adrian", 2)]
    assert len({j.key for j in jobs}) == 7
    generated = episode_jobs("procedural", 3, seed=5, houses_dir=None)
    assert [j.seed for j in generated] == [5, 6, 7]


def test_house_files_skip_their_episode_files_and_an_empty_folder_is_an_error(tmp_path):
    (tmp_path / "a.json").write_text("{}")
    (tmp_path / "a.episodes.json").write_text("[]")
    assert [j.house.endswith("a.json") for j in episode_jobs("file", 2, 0, tmp_path)] == [True, True]
    with pytest.raises(EvalError, match="needs --houses"):
        episode_jobs("gibson", 1, 0, tmp_path / "missing")
    with pytest.raises(EvalError, match=r"no \*.npz"):
        episode_jobs("gibson", 1, 0, tmp_path)


def test_code_version_names_the_commit_and_only_code_changes_mark_it(tmp_path, monkeypatch):
    import subprocess

    from lab.eval import jobs as evaluate

    repo = tmp_path / "repo"
    for folder in ("shared", "lab", "runs"):
        (repo / folder).mkdir(parents=True)
    (repo / "shared" / "a.py").write_text("x = 1\n")
    (repo / "lab" / "b.py").write_text("y = 1\n")
    (repo / "runs" / "results.jsonl").write_text("{}\n")

    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(repo), *args], check=True, capture_output=True, text=True).stdout

    git("init", "-q")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "init")
    head = git("rev-parse", "--short=12", "HEAD").strip()
    monkeypatch.setattr(evaluate, "REPO_ROOT", repo)

    def fresh() -> str | None:
        evaluate.code_version.cache_clear()
        return evaluate.code_version()

    assert fresh() == head
    (repo / "runs" / "results.jsonl").write_text("{}\n{}\n")  # results appended to a committed file
    assert fresh() == head
    (repo / "lab" / "b.py").write_text("y = 2\n")  # the lab runs the oracle and the audit: code too
    assert fresh() == head + "+changes"
    (repo / "lab" / "b.py").write_text("y = 1\n")
    assert fresh() == head
    (repo / "shared" / "a.py").write_text("x = 2\n")
    assert fresh() == head + "+changes"
    monkeypatch.setattr(evaluate, "REPO_ROOT", tmp_path / "not-a-repo")
    assert fresh() is None
    evaluate.code_version.cache_clear()


def test_turns_advance_every_method_together_and_skip_what_is_done(tmp_path):
    from lab.eval.jobs import ResultsLog, pending_turns
    from lab.eval.run import run_eval

    methods = parse_methods("fbe,lfg")
    jobs = episode_jobs("procedural", 5, 0, None)
    results = ResultsLog(tmp_path / "results.jsonl")
    results.append({"method": "lfg", "job": jobs[0].key})
    results.append({"method": "fbe", "job": jobs[2].key})

    def plan(turn):
        return [(m.label, [jobs.index(j) for j in pending])
                for m, pending in pending_turns(methods, jobs, results, turn)]

    assert plan(None) == [("fbe", [0, 1, 3, 4]), ("lfg", [1, 2, 3, 4])]
    assert plan(2) == [("fbe", [0, 1]), ("lfg", [1]), ("fbe", [3]), ("lfg", [2, 3]), ("fbe", [4]), ("lfg", [4])]
    with pytest.raises(EvalError, match="at least 1"):
        run_eval(methods, jobs, tmp_path, turn=0)


def test_the_eval_command_refuses_a_turn_of_no_episodes(tmp_path):
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-m", "lab.cli", "eval", "--methods", "fbe", "--episodes", "2",
                           "--turn", "0", "--out", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert done.returncode != 0 and "--turn is a number of episodes" in done.stderr
    assert not (tmp_path / "results.jsonl").exists()
