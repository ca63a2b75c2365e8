"""Sweeps: per-job results saved as they finish, resume runs only what is missing, retries,
chains that stop, and the Ray executor giving the serial executor's numbers."""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from normsim.cli import main
from normsim.errors import NormsimError
from normsim.experiments import compare, tasks
from normsim.experiments.executors import SerialExecutor, make_executor
from normsim.experiments.sweep import Job, SweepOptions, run_sweep

SMALL = dict(scenarios=("cocktail_party",), learners=("cnirl", "bc"), objects=(1,), seeds=(0, 1), demos=20,
             iterations=8, eval_episodes=10)


def without_timing(results: dict) -> dict:
    return {job_id: {k: v for k, v in r.items() if k != "timing"} for job_id, r in results.items()}


def statuses(out: Path) -> dict[str, str]:
    return {row["id"]: row["status"] for row in json.loads((out / "sweep.json").read_text())["jobs"]}


def test_ray_and_serial_give_the_same_results(tmp_path):
    pytest.importorskip("ray")
    grid = compare.Grid(**SMALL)
    _, serial = compare.run(grid, tmp_path / "serial", SweepOptions(progress=False))
    _, on_ray = compare.run(grid, tmp_path / "ray", SweepOptions(executor="ray", progress=False))
    assert len(serial.results) == 4 and not serial.failed and not on_ray.failed
    assert without_timing(on_ray.results) == without_timing(serial.results)
    # the tables agree too, and every job's file was written by the driver
    rows = lambda out: [{k: v for k, v in r.items() if k != "seconds_per_iteration"}  # noqa: E731
                        for r in json.loads((out / "results.json").read_text())["rows"]]
    assert rows(tmp_path / "ray") == rows(tmp_path / "serial")
    assert len(list((tmp_path / "ray" / "jobs").glob("*.json"))) == 4
    assert set(statuses(tmp_path / "ray").values()) == {"ran"}


def test_a_killed_sweep_resumes_with_only_the_missing_jobs(tmp_path):
    out = tmp_path / "sweep"
    command = [sys.executable, "-m", "normsim.cli", "sweep", "--scenario", "cocktail_party", "--learner", "cnirl",
               "--objects", "1", "2", "--seeds", "0", "1", "2", "--demos", "20", "--iterations", "30",
               "--eval-episodes", "10", "--out", str(out)]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    jobs = out / "jobs"
    deadline = time.time() + 120
    while time.time() < deadline and len(list(jobs.glob("[!.]*.json"))) < 2 and process.poll() is None:
        time.sleep(0.05)
    process.send_signal(signal.SIGKILL)
    process.wait()
    kept = {p.name: p.read_bytes() for p in jobs.glob("[!.]*.json")}  # not a temp file the kill left
    assert 2 <= len(kept) < 6, "the sweep was to be killed part-way"
    assert all(json.loads(data)["result"]["curve"]["help_rate"] for data in kept.values())  # whole files only

    assert main(command[3:] + ["--resume"]) == 0
    status = statuses(out)
    assert sorted(i for i, s in status.items() if s == "resumed") == sorted(n.removesuffix(".json") for n in kept)
    assert sum(s == "ran" for s in status.values()) == 6 - len(kept)
    assert all(jobs.joinpath(name).read_bytes() == data for name, data in kept.items())  # untouched
    rows = json.loads((out / "results.json").read_text())["rows"]
    assert len(rows) == 6 and all(r["status"] == "done" for r in rows)


def test_an_earlier_sweep_is_not_overwritten_without_resume(tmp_path):
    grid = compare.Grid(**{**SMALL, "learners": ("bc",), "seeds": (0,)})
    compare.run(grid, tmp_path, SweepOptions(progress=False))
    with pytest.raises(NormsimError, match="--resume"):
        compare.run(grid, tmp_path, SweepOptions(progress=False))
    _, again = compare.run(grid, tmp_path, SweepOptions(resume=True, progress=False))
    assert again.ran == [] and len(again.resumed) == 1


def test_a_changed_setting_is_a_new_job():
    job = Job("train", "cocktail_party", "cnirl", 2, 0, {"iterations": 10})
    assert job.id == Job("train", "cocktail_party", "cnirl", 2, 0, {"iterations": 10}).id
    assert job.id != Job("train", "cocktail_party", "cnirl", 2, 0, {"iterations": 11}).id
    assert job.id != Job("train", "cocktail_party", "cnirl", 2, 1, {"iterations": 10}).id


@pytest.fixture
def toy_tasks(monkeypatch, tmp_path):
    """Tasks that fail on purpose: ``flaky`` fails its first attempt, ``broken`` every one."""
    calls: list[str] = []

    def flaky(job, workdir):
        calls.append(job.id)
        if calls.count(job.id) == 1:
            raise RuntimeError("first attempt fails")
        return {"value": job.seed}

    def broken(job, workdir):
        calls.append(job.id)
        raise ValueError(f"bad input {job.seed}")

    def grow(job, workdir):
        calls.append(job.id)
        return {"value": job.objects, "stop": "too big" if job.objects >= 2 else None}

    for name, task in (("flaky", flaky), ("broken", broken), ("grow", grow)):
        monkeypatch.setitem(tasks.TASKS, name, task)
    return calls


def test_a_failing_job_is_retried_then_reported_without_stopping_the_others(tmp_path, toy_tasks):
    flaky = Job("flaky", "toy", "x", 1, 0)
    broken = Job("broken", "toy", "x", 1, 1)
    fine = Job("grow", "toy", "x", 1, 2)
    result = run_sweep([(flaky,), (broken,), (fine,)], tmp_path, SerialExecutor(), retries=2, progress=False)
    assert result.results[flaky.id] == {"value": 0} and result.results[fine.id]["value"] == 1
    assert toy_tasks.count(flaky.id) == 2 and toy_tasks.count(broken.id) == 3  # 1 + 2 retries
    assert "ValueError: bad input 1" in result.failed[broken.id]
    failure = json.loads((tmp_path / "jobs" / f"{broken.id}.failed.json").read_text())
    assert failure["attempts"] == 3 and "bad input" in failure["traceback"]
    assert statuses(tmp_path)[broken.id] == "failed"
    # a resume tries the failed job again, and only it
    toy_tasks.clear()
    run_sweep([(flaky,), (broken,), (fine,)], tmp_path, SerialExecutor(), retries=0, resume=True, progress=False)
    assert toy_tasks == [broken.id]


def test_a_chain_stops_where_a_job_says_so(tmp_path, toy_tasks):
    chain = [Job("grow", "toy", "x", n, 0) for n in (1, 2, 3, 4)]
    result = run_sweep([chain], tmp_path, SerialExecutor(), progress=False)
    assert toy_tasks == [chain[0].id, chain[1].id] and chain[2].id not in result.results
    assert statuses(tmp_path)[chain[3].id].startswith("not needed")
    toy_tasks.clear()
    run_sweep([chain], tmp_path, SerialExecutor(), resume=True, progress=False)
    assert toy_tasks == []  # the stop was saved with the result


def test_without_ray_the_ray_executor_says_how_to_install_it(monkeypatch, capsys, tmp_path):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(NormsimError, match=r"pip install 'normsim\[ray\]'"):
        make_executor("ray")
    assert main(["sweep", "--scenario", "cocktail_party", "--learner", "bc", "--out", str(tmp_path / "x"),
                 "--executor", "ray"]) == 2
    assert "normsim[ray]" in capsys.readouterr().err and not (tmp_path / "x").exists()
    with pytest.raises(NormsimError, match="--executor ray"):
        make_executor("serial", address="auto")



def times_ten(job, workdir):
    """A user's own task, named by its import path (``test_sweeps:times_ten``)."""
    return {"value": 10 * job.seed}


def test_a_task_of_your_own_runs_by_its_import_path(tmp_path):
    jobs = [Job(f"{__name__}:times_ten", "toy", "x", 1, seed) for seed in (1, 2)]
    result = run_sweep([(j,) for j in jobs], tmp_path, SerialExecutor(), progress=False)
    assert [result.of(j)["value"] for j in jobs] == [10, 20]
    missing = Job("no_such_task", "toy", "x", 1, 0)
    failed = run_sweep([(missing,)], tmp_path / "other", SerialExecutor(), retries=0, progress=False)
    assert "unknown task 'no_such_task'" in failed.failed[missing.id]
