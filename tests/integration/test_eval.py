"""`lfg eval` end to end: both topologies give identical episodes, and a rerun resumes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lab.eval.jobs import ResultsLog, episode_jobs, parse_methods
from lab.eval.report import write_report
from lab.eval.run import run_eval

pytestmark = pytest.mark.integration

FIELDS = ("method", "job", "house", "goal", "success", "spl", "soft_spl", "dtg_m", "steps", "path_length_m",
          "turn_backs")


def _row(r: dict) -> tuple:
    # metrics compared to 1e-9: one CI run differed in the 16th digit of an SPL, same steps and path
    return tuple(round(r[f], 9) if isinstance(r[f], float) else r[f] for f in FIELDS)


def _rows(path) -> dict:
    return {(r["method"], r["job"]): _row(r) for r in map(json.loads, path.open())}


def test_inproc_and_processes_topologies_give_identical_episodes_and_a_rerun_skips_what_is_done(tmp_path):
    # random scores go through the LLM service and the planner's scores wait, so the comparison covers them
    methods = parse_methods("fbe,random")
    jobs = episode_jobs("procedural", 2, seed=7, houses_dir=None)
    for topology in ("processes", "inproc"):
        run_eval(methods, jobs, tmp_path / topology, scores_wait_s=60, max_steps=120, topology=topology)
    processes, inproc = _rows(tmp_path / "processes" / "results.jsonl"), _rows(tmp_path / "inproc" / "results.jsonl")
    # a row with a step decided on a timeout says it depended on timing (seen in CI: a frame mapped without its
    # detections at a stack's start); the claim is that every other lockstep row is the same in both topologies
    timed_out = {(r["method"], r["job"]) for topology in ("processes", "inproc")
                 for r in map(json.loads, (tmp_path / topology / "results.jsonl").open()) if r["timed_out_steps"]}
    assert len(processes) == len(inproc) == 4 and len(timed_out) <= 1, timed_out
    assert {k: v for k, v in processes.items() if k not in timed_out} == \
        {k: v for k, v in inproc.items() if k not in timed_out}

    log = tmp_path / "inproc" / "results.jsonl"
    lines = log.read_text().splitlines()
    log.write_text("\n".join(lines[:-1]) + "\n" + lines[-1][:20])  # a crash in the middle of the last line
    assert len(ResultsLog(log).rows) == 3
    run_eval(methods, jobs, tmp_path / "inproc", scores_wait_s=60, max_steps=120, topology="inproc")
    rows = [json.loads(line) for line in log.read_text().splitlines() if line.startswith("{") and line.endswith("}")]
    rerun = {(r["method"], r["job"]): _row(r) for r in rows if r["timed_out_steps"] == 0}
    assert len(rows) == 4 and {k: v for k, v in processes.items() if k not in timed_out and k in rerun} == \
        {k: v for k, v in rerun.items() if k not in timed_out}

    report = write_report(tmp_path / "processes" / "results.jsonl", tmp_path / "processes", title="test")
    assert report["episodes"] == 4 and set(report["methods"]) == {"fbe", "random"}
    for name in ("summary.json", "summary.md", "summary.png"):
        assert (tmp_path / "processes" / name).stat().st_size > 0


def test_the_score_audit_pairs_what_the_oracle_published_with_the_truth_it_came_from(tmp_path):
    # the oracle publishes pos = truth, so an audit that pairs scores with the wrong cluster, world or goal shows
    jobs = episode_jobs("procedural", 1, seed=3, houses_dir=None)
    run_eval(parse_methods("fbe,oracle"), jobs, tmp_path, scores_wait_s=30, max_steps=150, topology="inproc")
    rows = {r["method"]: r for r in map(json.loads, (tmp_path / "results.jsonl").open())}
    assert rows["fbe"]["score_audit"] is None  # nothing scores for FBE
    audit = rows["oracle"]["score_audit"]
    assert all(pos == truth and neg == 1.0 - truth for truth, pos, neg in audit)
    assert {truth for truth, _, _ in audit} == {0.0, 1.0}  # this episode scores clusters of both kinds
    report = write_report(tmp_path / "results.jsonl", tmp_path, title="audit")
    assert report["methods"]["oracle"]["audited_clusters"] == len(audit)
    assert report["methods"]["oracle"]["score_auc"] == {"mean": 1.0, "low": 1.0, "high": 1.0}


def test_the_sim_asks_only_for_goals_its_camera_can_see(tmp_path):
    # a Gibson-format map: a 14 m corridor with a chair at its east end, and a bed bricked into the wall
    # beside it (0.4 m from the corridor's navigable floor, none around it), as 86 objects of the real maps are
    from services.sim.episodes import generate_episode
    from services.sim.gibson import gibson_categories
    from services.sim.service import episode_seed
    from services.sim.worlds import load_world

    channel = {name: k for k, name in enumerate(gibson_categories(), start=1)}
    sem_map = np.zeros((16, 70, 300), dtype=np.uint8)
    sem_map[0, 10:50, 10:290] = 1
    sem_map[channel["chair"], 25:31, 280:286] = 1
    sem_map[channel["bed"], 57:63, 100:140] = 1  # past the floor the loader adds for the robot's radius
    np.savez(tmp_path / "Walled.npz", sem_map=sem_map, origin_cm=np.zeros(2), floor_height_m=np.float64(0.0),
             cell_cm=np.int64(5))
    jobs = episode_jobs("gibson", 7, seed=0, houses_dir=tmp_path)
    _, world, _ = load_world("gibson", "Walled", 0, tmp_path)
    blind = {generate_episode(world, seed=episode_seed(0, j.episode_index), episode_id="x").object_category
             for j in jobs}
    assert blind == {"chair", "bed"}  # without the camera's check the bed would be asked for

    run_eval(parse_methods("fbe"), jobs, tmp_path / "out", houses_dir=tmp_path, scores_wait_s=30, max_steps=5,
             topology="inproc")
    rows = [json.loads(line) for line in (tmp_path / "out" / "results.jsonl").open()]
    assert len(rows) == 7 and {r["goal"] for r in rows} == {"chair"}


def test_an_episode_the_sim_refuses_is_a_row_of_its_own_left_out_of_the_metrics_and_never_asked_again(tmp_path):
    import fcntl

    from lab.eval.jobs import EvalError
    from services.sim.generator import generate_house
    from services.sim.house import save_house

    houses = tmp_path / "houses"
    houses.mkdir()
    save_house(generate_house(3), houses / "a-good.json")
    (houses / "b-torn.json").write_text('{"name": "torn", "rooms": [')  # a house file cut off mid-write
    methods, jobs = parse_methods("fbe"), episode_jobs("file", 2, 0, houses)
    out = tmp_path / "out"
    run_eval(methods, jobs, out, max_steps=40, topology="inproc", plot_episodes=0, houses_dir=houses)
    rows = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    refused = [r for r in rows if r["end_reason"] == "refused"]
    assert len(rows) == 2 and len(refused) == 1 and "b-torn" in refused[0]["house"]
    assert "success" not in refused[0] and refused[0]["refusal"]

    run_eval(methods, jobs, out, max_steps=40, topology="inproc", plot_episodes=0, houses_dir=houses)
    assert len((out / "results.jsonl").read_text().splitlines()) == 2  # nothing ran again
    report = write_report(out / "results.jsonl", out, title="test")
    assert report["episodes"] == 1 and report["methods"]["fbe"]["episodes"] == 1 and report["refused"] == {"fbe": 1}
    assert "1 episodes the sim refused" in (out / "summary.md").read_text()

    with (out / "results.lock").open("w") as held:  # another eval writing the same folder
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(EvalError, match="another lfg eval is writing"):
            run_eval(methods, jobs, out, max_steps=40, topology="inproc", plot_episodes=0, houses_dir=houses)
