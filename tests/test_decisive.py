"""The pre-registered suite's plumbing: its plan stage by stage, the extension of a finished
run (bit for bit a fresh run), and ``report --budget decisive`` rebuilding the page and
figures byte for byte from a folder of results alone.

The report's fixture is synthetic: compact results written with the specs of the real
jobs and returns chosen so that each verdict of section 6.3 is reached, which a real tiny
run could not do (tiny runs learn nothing)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from training.experiments import common, decisive, decisive_plan, decisive_report
from training.experiments.__main__ import main
from training.experiments.common import BUDGETS, SMOKE_TRAIN, Budget, write_json_atomic

TINY = Budget(
    "decisive",
    seeds=(0, 1, 2, 3, 4),
    steps=80,  # two iterations of 4 worlds x 10 steps; stage A extends by one
    train={**SMOKE_TRAIN, "precision": "fp32"},
    pretrain=BUDGETS["smoke"].pretrain,
    extension=40,
    cap=160,
)
ITERATION = 40
EPISODES = 20


def _write_run(root: Path, job, returns: list[float], final: np.ndarray, codec=False) -> None:
    folder = root / job.name
    folder.mkdir(parents=True, exist_ok=True)
    rows = []
    for i, ret in enumerate(returns, 1):
        row = {"iteration": i, "step": i * ITERATION, "episode_return": ret}
        if codec:
            row.update({"codec/recon_error": 0.2, "codec/ood_rate": 0.9})
            row.update({"codec/recon_mse": 0.19, "codec/recon_size_ce": 0.01})
        rows.append(row)
    (folder / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    evaluation = {"iteration": len(returns), "mean": float(final.mean()), "returns": final.tolist()}
    (folder / "eval.jsonl").write_text(json.dumps(evaluation) + "\n")
    write_json_atomic(folder / "DONE", {"job": job.spec(), "wall_s": 1.0, "result": {"sps": 99}})


def _fixture(root: Path, rising_d4: bool = False) -> None:
    """Every job of the suite finished at B = 80 (flat no-comms curves plateau at once),
    with final returns: agnostic 10, none 5, specific 9.9, random 1, the 1-3-set codec
    well above no comms at 4 agents and below it at 10."""
    rng = np.random.default_rng(0)
    level = {"none": 5.0, "agn-uniform": 10.0, "spec": 9.9, "r123": 8.0}
    sizes = {"size_3": 0.01, "size_4": 0.9, "size_5": 1.0, "noise": 1.0}
    probe = {"rollout": sizes, "uniform": sizes}
    for s in TINY.seeds:
        for kind in decisive.CODECS:
            job = decisive.codec(TINY, kind, s)
            write_json_atomic(
                root / job.name / "DONE",
                {
                    "job": job.spec(),
                    "wall_s": 1.0,
                    "result": {"threshold": 0.1, "flag_rate": probe},
                },
            )
        for cond in decisive.CONDITIONS.values():
            job = decisive.run(TINY, cond, s, 80)
            base = next((v for k, v in level.items() if k in cond.id), 7.0)
            if cond.id == "D10-agn-r123":
                base = 2.0
            final = base + rng.normal(0, 0.1, EPISODES) + 0.05 * s
            curve = [base, base] if not (rising_d4 and cond.id == "D4-none") else [1.0, 5.0]
            _write_run(root, job, curve, final, codec=cond.comms == "agnostic")
    for key in decisive.RANDOM:
        job = decisive.reference(TINY, key)
        write_json_atomic(root / job.name / "eval.json", {"mean": 1.0, "returns": [1.0] * EPISODES})
        write_json_atomic(root / job.name / "DONE", {"job": job.spec(), "wall_s": 1.0})


def test_the_report_applies_the_registered_rules_and_is_byte_for_byte(tmp_path):
    root, docs = tmp_path / "results" / "decisive", tmp_path / "docs"
    _fixture(root)
    page = decisive_report.write(root, TINY, docs)
    first = {p.name: p.read_bytes() for p in [page, *sorted((docs / "figures").glob("*.png"))]}
    assert {"results.md", "plateau.png", "training_curves.png"} <= set(first)
    decisive_report.write(root, TINY, docs)
    again = {p.name: p.read_bytes() for p in [page, *sorted((docs / "figures").glob("*.png"))]}
    assert again == first  # a second report over the same data: the same bytes

    fam = decisive_report.family(root, TINY, TINY.seeds)
    assert fam["1b"]["verdict"] == "holds" and fam["1b"]["welch"]["diff"] == pytest.approx(5, 0.01)
    assert fam["2-10"]["verdict"] == "contradicted (reversed)"
    # 0.1 above specific is inside delta = 0.1 x (5 - 1): "no benefit"
    assert fam["1a"]["verdict"] == "contradicted (no benefit)"
    assert fam["4a"]["p"] == 1 and fam["4a"]["verdict"] == "not decided"  # exp. 4 not run
    assert "experiment 4 runs only once 1b holds" in page.read_text()
    assert all(c["p_adj"] >= c["p"] for c in fam.values())
    c3 = decisive_report.claim3(decisive_report.Results(root, TINY, TINY.seeds))
    assert c3["3a"]["verdict"] == "contradicted"  # error 0.2 above threshold 0.1 in every seed
    assert c3["3b-4"]["verdict"] == "holds"
    text = page.read_text()
    assert "| 1b |" in text and "**holds**" in text and "B(D4) = 80" in text
    gains = text.split("Plateau gain", 1)[1].split("\n\n", 2)[1].splitlines()
    assert gains[0] == "| condition | B | gain | rule |"
    assert all(row.endswith("| plateaued |") for row in gains[2:]) and len(gains) > 2
    assert str(tmp_path) not in text.replace(str(root), "")


def test_stage_a_extends_a_rising_baseline_before_anything_else(tmp_path):
    root = tmp_path / "decisive"
    _fixture(root, rising_d4=True)
    state = decisive.budgets(root, TINY, TINY.seeds, pilot=lambda root: True)
    assert state["D4"]["B"] is None and state["D4"]["next_t"] == 120
    assert state["D5"]["B"] == 80 and state["D5"]["plateaued"]
    jobs = decisive_plan.plan(root, TINY, TINY.seeds)
    first = jobs[: len(TINY.seeds)]
    assert [j.config["steps"] for j in first] == [120] * 5
    assert all(j.name.startswith("runs/discovery-n4-none-s") for j in first)
    # a group whose budget is unknown has none of its other conditions planned
    assert not any("discovery-n4-agnostic" in j.name for j in jobs)
    assert any(j.name.startswith("runs/discovery-n5-agnostic") for j in jobs)
    # the finished 80-step runs are extended, not refused
    assert not common.is_done(root, first[0])


def test_a_cut_short_extension_keeps_the_stage_where_its_longest_run_went(tmp_path):
    """Seeds 0-1 extended to 120 steps, seed 2's extension stopped before its DONE (a session
    that ended): the stage stays at 120 and plans seed 2 to 120, not every seed back to 80,
    which would refuse the finished 120-step runs."""
    root = tmp_path / "decisive"
    _fixture(root, rising_d4=True)
    cond = decisive.CONDITIONS["D4-none"]
    for s in (0, 1):
        longer = decisive.run(TINY, cond, s, 120)
        _write_run(root, longer, [1.0, 2.0, 3.0], np.full(EPISODES, 5.0))
    (root / decisive.run(TINY, cond, 2, 80).name / "DONE").unlink()
    state = decisive.budgets(root, TINY, TINY.seeds, pilot=lambda root: True)
    assert state["D4"]["B"] is None and state["D4"]["next_t"] == 120
    jobs = decisive_plan.plan(root, TINY, TINY.seeds)[: len(TINY.seeds)]
    assert [j.config["steps"] for j in jobs] == [120] * 5
    assert [common.is_done(root, j) for j in jobs] == [True, True, False, False, False]


def test_job_names_tell_the_two_rollout_codecs_apart():
    names = {decisive.run(TINY, c, 0, 80).name for c in decisive.CONDITIONS.values()}
    assert len(names) == len(decisive.CONDITIONS)
    assert "runs/discovery-n4-agnostic-flocking-rollout1234-s0" in names
    assert "runs/discovery-n4-agnostic-rollout1234-s0" in names


def test_an_extended_run_is_a_fresh_run_bit_for_bit(tmp_path):
    """Section 3's condition for starting runs before B is known: a finished run resumed
    with more steps equals one started with them (the metrics, the evaluations, the
    weights)."""
    import torch

    cond = decisive.CONDITIONS["D4-none"]
    short, long = decisive.run(TINY, cond, 0, 80), decisive.run(TINY, cond, 0, 120)
    extended, fresh = tmp_path / "extended", tmp_path / "fresh"
    assert common.run_jobs([short], extended, threads=1).ok
    assert common.run_jobs([long], extended, threads=1).done == [long.name]
    assert common.run_jobs([long], fresh, threads=1).ok
    drop = ("rollout_sps", "update_sps", "sps")
    for name in ("metrics.jsonl", "eval.jsonl"):
        rows = [
            [
                {k: v for k, v in json.loads(line).items() if k not in drop}
                for line in (folder / long.name / name).read_text().splitlines()
            ]  # fmt: skip
            for folder in (extended, fresh)
        ]
        assert rows[0] == rows[1] and len(rows[0]) >= 3
    a, b = (
        torch.load(f / long.name / "checkpoint.pt", weights_only=True) for f in (extended, fresh)
    )
    assert all(torch.equal(a["agent"][k], b["agent"][k]) for k in a["agent"])
    done = json.loads((extended / long.name / "DONE").read_text())
    assert done["job"]["config"]["steps"] == 120 and done["result"]["resumed"] is True


def test_a_shorter_finished_run_is_extended_but_a_longer_one_is_refused(tmp_path):
    cond = decisive.CONDITIONS["D5-none"]
    job = decisive.run(TINY, cond, 0, 120)
    write_json_atomic(tmp_path / job.name / "DONE", {"job": job.spec()})
    shorter = dataclasses.replace(job, config={**job.config, "steps": 80})
    with pytest.raises(common.ExperimentError, match="another configuration"):
        common.is_done(tmp_path, shorter)
    assert common.is_done(tmp_path, job)


def test_the_suite_command_prints_its_plan_and_estimate(tmp_path, capsys):
    argv = ["decisive", "--budget", "decisive", "--out", str(tmp_path), "--plan"]
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert "D4: stage A, no-comms runs to 2M" in err and "core-hours" in err
    assert "P: waits for the Pursuit pilot" in err
    assert not any(tmp_path.iterdir())  # --plan writes nothing
    assert main(["decisive", "--budget", "smoke", "--out", str(tmp_path), "--plan"]) == 2


def test_commit_records_a_finished_jobs_compact_results_only(tmp_path):
    import subprocess

    def git(*argv: str) -> str:
        out = subprocess.run(["git", *argv], cwd=tmp_path, capture_output=True, text=True)
        assert out.returncode == 0, out.stderr
        return out.stdout

    git("init", "-q")
    git("config", "user.email", "t@example.com")
    git("config", "user.name", "t")
    (tmp_path / ".gitignore").write_text("*.pt\n")
    root = tmp_path / "results" / "decisive"
    job = decisive.reference(TINY, "D4")
    write_json_atomic(root / job.name / "DONE", {"job": job.spec()})
    (root / job.name / "checkpoint.pt").write_bytes(b"weights")
    write_json_atomic(root / "manifest.json", {"budget": "decisive"})
    (tmp_path / "unrelated.txt").write_text("not committed")
    git("add", "unrelated.txt")  # someone else's staged change stays out of the commit
    common.git_committer(root)(job)
    committed = git("show", "--name-only", "--format=%s", "HEAD").split()
    assert committed[0] == "results:" and committed[1].endswith(f"results/decisive/{job.name}")
    assert f"results/decisive/{job.name}/DONE" in committed
    assert "results/decisive/manifest.json" in committed
    assert not any(name.endswith(".pt") or name == "unrelated.txt" for name in committed)


def test_git_keeps_the_policies_experiment_4_deploys_and_no_other():
    """Experiment 4's deployments may run on a machine that did not train their policy
    (amendment 2026-12-19 (b)): the repository's ignore rules keep exactly those policies."""
    import subprocess

    repo = Path(__file__).resolve().parents[1]

    def kept(job_name: str, file: str) -> bool:
        path = f"results/decisive/{job_name}/{file}"
        ignored = subprocess.run(["git", "check-ignore", "-q", path], cwd=repo, check=False)
        assert ignored.returncode in (0, 1), path  # 0 ignored, 1 kept, else not a repository
        return ignored.returncode == 1

    budget = BUDGETS["decisive"]
    sources = {
        decisive.deployment(budget, s, 1, label).source
        for s in budget.seeds
        for label in decisive.DEPLOYMENTS
    }
    runs = {
        decisive.run(budget, cond, s, 1).name
        for s in budget.seeds
        for cond in (*decisive.CONDITIONS.values(), *decisive.EXP4.values())
    }
    retrained = {
        decisive.deployed_run(budget, s, 1).name for s in decisive.RETRAINED_FOR_DEPLOYMENT
    }
    assert len(sources) == len(budget.seeds) and retrained <= sources
    assert sources - retrained < runs
    assert all(kept(name, "policy.pt") and not kept(name, "checkpoint.pt") for name in sources)
    assert not any(kept(name, "policy.pt") for name in runs - sources)


def test_experiment_4_is_planned_only_once_1b_holds_on_the_whole_family(tmp_path, monkeypatch):
    root = tmp_path / "decisive"
    _fixture(root)
    monkeypatch.setattr(decisive, "pilot_passed", lambda root: True)
    jobs = {job.name: job for job in decisive_plan.plan(root, TINY, TINY.seeds)}
    assert "runs/discovery-n4-agnostic-uniform1234-range0.35-s0" in jobs
    # amendment 2026-12-20: seed 0's deployments read its run trained again, the others
    # the condition's run; the retrained run is the same computation under another name
    sources = {job.seed: job.source for name, job in jobs.items() if "@" in name}
    retrained = "runs/discovery-n4-agnostic-uniform1234-s0-retrained"
    assert sources[0] == retrained and sources[1] == "runs/discovery-n4-agnostic-uniform1234-s1"
    recorded = jobs["runs/discovery-n4-agnostic-uniform1234-s0"]
    assert jobs[retrained] == dataclasses.replace(recorded, name=retrained)
    # the deployments first (they complete 4b), then 4a's condition for every seed, then
    # the secondary conditions
    trainings = {
        decisive.run(TINY, cond, s, 80).name: "4a" if cond.id == decisive.EXP4_CLAIMED else "2nd"
        for cond in decisive.EXP4.values()
        for s in TINY.seeds
    }
    kinds = ["deploy" if "@" in name else trainings.get(name) for name in jobs]
    kinds = [kind for kind in kinds if kind is not None]
    assert kinds == sorted(kinds, key=["deploy", "4a", "2nd"].index)
    assert kinds.count("4a") == len(TINY.seeds) and kinds.count("2nd") == 2 * len(TINY.seeds)
    monkeypatch.setattr(decisive, "pilot_passed", lambda root: None)  # Pursuit not decided
    names = {job.name for job in decisive_plan.plan(root, TINY, TINY.seeds)}
    assert not any("range0.35" in name for name in names)


def test_experiment_4_deploys_seed_0s_retrained_run_and_the_page_says_so(tmp_path):
    """Amendment 2026-12-20: seed 0's recorded D4-agn-uniform run has no policy on any
    machine, so 4b and the deployment costs read its run trained again, and the page gives
    both runs' final evaluations and CPUs; the recorded run keeps its place in 1b."""
    root = tmp_path / "results" / "decisive"
    _fixture(root)
    recorded = decisive.run(TINY, decisive.CONDITIONS["D4-agn-uniform"], 0, 80)
    again = decisive.deployed_run(TINY, 0, 80)
    assert again.name == f"{recorded.name}-retrained"
    recorded_final = decisive.read_jsonl(root / recorded.name / "eval.jsonl")[-1]["returns"]
    again_final = np.array(recorded_final)
    again_final[:3] += 1.0  # the two trainings' policies agree on all but 3 episodes
    _write_run(root, again, [10.0, 10.0], again_final, codec=True)
    for job, cpu, final in ((recorded, "CPU A", 10.25), (again, "CPU B", 10.5)):
        done = json.loads((root / job.name / "DONE").read_text())
        done.update(machine={"cpu": cpu}, result={"eval_return": final})
        write_json_atomic(root / job.name / "DONE", done)
    for s in TINY.seeds:
        for k, label in enumerate(decisive.DEPLOYMENTS):
            job = decisive.deployment(TINY, s, 80, label)
            mean = 9.0 - k + 0.1 * s
            evaluation = {"mean": mean, "returns": [mean] * EPISODES}
            write_json_atomic(root / job.name / "eval.json", evaluation)
            write_json_atomic(root / job.name / "DONE", {"job": job.spec(), "wall_s": 1.0})
    res = decisive_report.Results(root, TINY, TINY.seeds)
    assert decisive.deployment(TINY, 0, 80, "full").source == again.name
    assert res.y("D4-agn-uniform@dropout0.5") == pytest.approx([7.0, 7.1, 7.2, 7.3, 7.4])
    assert res.y("D4-agn-uniform")[0] != 10.5  # 1b: the recorded run's final evaluation
    text = decisive_report.write(root, TINY, tmp_path / "docs").read_text()
    assert "Seed 0's deployed policy is its run trained again" in text
    assert "10.50 (CPU B) against the recorded run's 10.25 (CPU A)" in text
    assert f"equal on {EPISODES - 3} of the {EPISODES} episodes" in text
    assert "| D4-agn-uniform, seed 0 trained again | D4 | 80 | 1/1 |" in text  # progress
    assert "| D4-agn-uniform@dropout0.5 | D4 | 80 | 5/5 |" in text
    # 4a waits on its trainings, no longer on 1b
    row_4a = next(line for line in text.splitlines() if line.startswith("| 4a |"))
    assert "not run: D4-agn-uniform-range0.35 0/5 |" in row_4a and "1b holds" not in row_4a


def test_a_failed_pilot_of_the_ladders_last_version_makes_pursuit_not_learnable(
    tmp_path, monkeypatch, capsys
):
    """Section 4: the last ladder step failed, so Pursuit never runs, 1c-s and 1c-n stay
    not decided at p = 1, and experiment 4 no longer waits for Pursuit; a failed pilot of
    an earlier version only waits for the next step."""
    import shutil

    from swarm_mj.tasks.pursuit import Pursuit
    from training.experiments import pursuit_pilot

    root = tmp_path / "results" / "decisive"
    _fixture(root)
    for folder in (root / "runs").glob("pursuit-*"):
        shutil.rmtree(folder)
    decisive.pilot_root(root).mkdir(parents=True)
    monkeypatch.setattr(decisive, "pilot_passed", lambda root: False)

    monkeypatch.setattr(pursuit_pilot, "LADDER_LAST", "pursuit-v999")  # not the last step
    state = decisive.budgets(root, TINY, TINY.seeds)
    assert state["P"]["B"] is None and not state["P"]["not_learnable"]
    names = {job.name for job in decisive_plan.plan(root, TINY, TINY.seeds)}
    assert not any("range0.35" in name for name in names)  # exp. 4 waits for Pursuit

    def whole_suite_core_hours() -> float:
        lines = decisive_plan.describe(root, TINY, TINY.seeds, [], 1)
        return float(lines[-1].split("~")[1].split(" core-hours")[0])

    waiting = whole_suite_core_hours()
    monkeypatch.setattr(pursuit_pilot, "LADDER_LAST", Pursuit.version)
    assert whole_suite_core_hours() < waiting  # a Pursuit that never runs costs nothing
    state = decisive.budgets(root, TINY, TINY.seeds)
    assert state["P"]["not_learnable"]
    names = {job.name for job in decisive_plan.plan(root, TINY, TINY.seeds)}
    assert not any(name.startswith(("runs/pursuit", "evals/random-pursuit")) for name in names)
    assert "runs/discovery-n4-agnostic-uniform1234-range0.35-s0" in names
    fam = decisive_report.family(root, TINY, TINY.seeds, with_exp4=False)
    assert fam["1c-s"]["p"] == 1 and fam["1c-n"]["verdict"] == "not decided"
    assert fam["1b"]["verdict"] == "holds"

    monkeypatch.setitem(BUDGETS, "decisive", TINY)
    assert main(["decisive", "--budget", "decisive", "--out", str(root.parent), "--plan"]) == 0
    assert f"P: {decisive.NOT_LEARNABLE}" in capsys.readouterr().err
    text = decisive_report.write(root, TINY, tmp_path / "docs").read_text()
    assert f"Pursuit {decisive.NOT_LEARNABLE}; p = 1" in text
    assert "Pursuit is **not learnable at this budget**" in text
    assert "waits for the Pursuit pilot" not in text


def test_the_suite_runs_stage_by_stage_to_the_end_and_then_skips_everything(
    tmp_path, monkeypatch, capsys
):
    """The command end to end at tiny size, one seed: stage A extends the no-comms runs
    until the rule fires or the cap, then every condition trains for its group's budget
    (Pursuit waits for its pilot); a second start finds nothing to do."""
    one_seed = dataclasses.replace(TINY, seeds=(0,))
    monkeypatch.setitem(BUDGETS, "decisive", one_seed)
    argv = ["decisive", "--budget", "decisive", "--out", str(tmp_path), "--quiet"]
    assert main(argv) == 0
    root = tmp_path / "decisive"
    state = decisive.budgets(root, one_seed, (0,))
    for group in ("D4", "D5", "D10"):
        B = state[group]["B"]
        assert B in (80, 120, 160)
        for cond in decisive.CONDITIONS.values():
            if cond.group == group:
                done = json.loads(
                    (root / decisive.run(one_seed, cond, 0, B).name / "DONE").read_text()
                )
                assert done["job"]["config"]["steps"] == B
    assert state["P"]["B"] is None and not (root / "runs" / "pursuit-n4-none-s0").exists()
    capsys.readouterr()
    assert main(argv) == 0
    assert "now: 0 jobs" in capsys.readouterr().err


def test_the_report_shows_the_pursuit_ladder_from_the_stored_pilots(tmp_path):
    """Each piloted version's row comes from its folder alone; a version without a stored
    random reference is not rerun with this code's rules (another version's)."""
    from swarm_mj.tasks.pursuit import Pursuit
    from training.experiments import pursuit_pilot

    pilot = common.resolve_budget("pilot")
    pilots = tmp_path / "results" / "pilot"
    old = pilots / "pursuit-v1" / "pilot"
    (old / "runs").mkdir(parents=True)
    current = pilots / Pursuit.version / "pilot"
    random = pursuit_pilot.random_reference(pilot)
    # the rule reads catches (the ``catch`` term), not the return with its shaping
    shaped = {"returns": [-1.0] * 100, "term_returns": {"catch": [0.0] * 100}}
    write_json_atomic(current / random.name / "eval.json", shaped)
    write_json_atomic(current / random.name / "DONE", {"job": random.spec()})
    for seed, catches in ((0, 1.0), (1, 0.2)):  # seed 1 falls short of +0.5
        run = pursuit_pilot.run(pilot, "none", seed)
        per_episode = [catches + 0.5 * (k % 2) for k in range(100)]
        row = {"returns": [c + 3.0 for c in per_episode], "term_returns": {"catch": per_episode}}
        (current / run.name).mkdir(parents=True)
        (current / run.name / "eval.jsonl").write_text(json.dumps(row) + "\n")
        write_json_atomic(current / run.name / "DONE", {"job": run.spec()})

    with pytest.raises(common.ExperimentError, match="cannot be rerun"):
        pursuit_pilot.random_catches(old, pilot)
    text = decisive_report.pilot_section(
        decisive_report.Results(tmp_path / "results" / "decisive", TINY, TINY.seeds)
    )
    assert "| pursuit-v1 | no random reference stored | - | - |" in text
    assert f"| {Pursuit.version} | +1.25 [1.20, 1.30] | +0.45 [0.40, 0.50] | fails |" in text


def test_pursuit_is_measured_in_catches_and_other_tasks_in_return():
    """Amendment of 2026-12-18: Pursuit's return includes the approach shaping, so its
    primary measure is the episode sum of the ``catch`` term."""
    stored = {"mean": 5.5, "returns": [5.0, 6.0], "term_returns": {"catch": [1.0, 2.0]}}
    pursuit = decisive_report.primary(stored, "pursuit")
    assert pursuit["returns"] == [1.0, 2.0] and pursuit["mean"] == 1.5
    assert decisive_report.primary(stored, "discovery") is stored
    # stored before pursuit-v6: no term sums, and the return was the catches
    assert decisive_report.primary({"returns": [3.0]}, "pursuit")["mean"] == 3.0
