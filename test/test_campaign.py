"""gravsnake campaign (gravsnake_sim/campaign, docs/campaigns.md): a spec checked before anything
runs; the same table on an embedded LocalCluster, on a scheduler and two worker processes started
here, and (the replay) in this process; no task lost when a worker is killed mid-campaign; a rerun
after an interruption runs only the missing tasks; a task that kills its worker twice is reported
'lost'; the plant-level fault spec passes its targets; the command's report and replay.

One LocalCluster and one external cluster serve the whole module (starting one takes seconds).
"""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from gravsnake_control.errors import SpecError
from gravsnake_sim.campaign import runner
from gravsnake_sim.campaign.report import summary, verdicts
from gravsnake_sim.campaign.spec import expand, load_spec, parse_spec
from gravsnake_sim.campaign.task import run_task

pytestmark = pytest.mark.timeout(300)
CLUSTER = pytest.mark.slow     # a Dask cluster (seconds to start) and closed-loop runs
BIN = Path(sys.executable).parent
SMALL = {
    "name": "small", "description": "prototype", "dynamics": "full", "seeds": [11],
    "moves": {"count": 2, "step_deg": [3, 8]},
    "laws": {"fast": {"rates_hz": [100, 250], "plant": "perturbed"}},
    "plant": {"mass": 0.1, "com_m": 0.01, "friction_scale": [0.5, 1.5], "encoder_noise_counts": 0.2},
    "controller": {"timeout_s": 10},
    "targets": {"fast": {"final_error_deg": 0.1, "setpoint_within_limit": True, "tilt_over_limit_counts": 1}},
}


def until(condition, timeout: float, what: str):
    """Wait for ``condition()`` to be truthy (polled), at most ``timeout`` s; its value."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"{what}: not within {timeout:g} s")


@pytest.fixture(scope="module")
def small_spec(tmp_path_factory):
    path = tmp_path_factory.mktemp("spec") / "small.yaml"
    path.write_text(yaml.safe_dump(SMALL))
    return load_spec(path)


@pytest.fixture(scope="module")
def local():
    """An embedded LocalCluster of 2 single-threaded worker processes, as the command makes one."""
    cluster, client = runner._cluster(2)
    yield client
    client.close()
    cluster.close()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def external():
    """`dask scheduler` and two `dask worker` processes (no nanny: a killed worker stays dead) on
    localhost; every process killed and reaped at teardown, whatever happened."""
    from distributed import Client
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = dict(os.environ, DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES=str(runner.ALLOWED_FAILURES),
               DASK_DISTRIBUTED__SCHEDULER__WORKER_SATURATION="1.0",    # as the embedded cluster
               DASK_DISTRIBUTED__SCHEDULER__WORK_STEALING="False",
               PYTHONPATH=str(Path(__file__).resolve().parent))     # this module's task functions
    procs = {}
    client = None
    try:
        procs["scheduler"] = subprocess.Popen(
            [str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        for name in ("w0", "w1"):
            procs[name] = subprocess.Popen(
                [str(BIN / "dask"), "worker", address, "--nthreads", "1", "--no-nanny", "--name", name,
                 "--no-dashboard"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                start_new_session=True)
        client = until(lambda: _connect(Client, address), 30, "the scheduler answering")
        client.wait_for_workers(2, timeout=60)
        yield address, client, procs
    finally:
        if client is not None:
            client.close()
        for p in procs.values():
            if p.poll() is None:
                p.kill()
            p.wait(10)


def _connect(Client, address):
    try:
        return Client(address, timeout=2)
    except OSError:
        return None


@pytest.fixture(scope="module")
def reference(small_spec, local, tmp_path_factory):
    """The small spec's table on the LocalCluster: (results folder, comparable rows)."""
    results = tmp_path_factory.mktemp("local")
    run = runner.run_campaign(small_spec, results, client=local, progress=False)
    assert (run.total, run.executed, run.errors, run.lost) == (4, 4, 0, 0)
    return results, runner.comparable(runner.read_table(results))


# ------------------------------------------------------------------------------- the spec
@pytest.mark.parametrize("change, field", [
    ({"seeds": []}, "seeds"),
    ({"laws": {"fastest": {"rates_hz": [100]}}}, "laws"),
    ({"laws": {"fast": {"rates_hz": [5]}}}, "laws.fast.rates_hz[0]"),
    ({"laws": {"fast": {"rates_hz": [100], "plant": "wobbly"}}}, "laws.fast.plant"),
    ({"moves": {"count": 0}}, "moves.count"),
    ({"moves": {"list": [{"joint": "joint_9", "start_deg": [0, 0], "target_deg": 10}]}}, "moves.list[0].joint"),
    ({"moves": {"list": [{"joint": "joint_2", "start_deg": [0], "target_deg": 10}]}}, "moves.list[0].start_deg"),
    ({"plant": {"friction_scale": [2, 1]}}, "plant.friction_scale"),
    ({"plant": {"mass_scale": 0.1}}, "plant"),
    ({"controller": {"tilt_limit_deg": "big"}}, "controller.tilt_limit_deg"),
    ({"faults": [{"name": "x", "kind": "meteor"}]}, "faults[0].kind"),
    ({"faults": [{"name": "x", "kind": "samples_lost"}]}, "faults[0]"),
    ({"faults": [{"name": "x", "kind": "samples_lost", "fraction": 2}]}, "faults[0].fraction"),
    ({"faults": [{"name": "x", "kind": "brake_slips", "joint": "joint_1"}]}, "faults[0].joint"),
    ({"targets": {"precise": {"final_error_deg": 0.1}}}, "targets"),
    ({"targets": {"fast": {"speed": 1}}}, "targets.fast"),
    ({"targets": {"fast": {"safe": False}}}, "targets.fast.safe"),
    ({"dynamics": "quantum"}, "dynamics"),
    ({"moves": {"count": 2, "th_deg": [12, 20], "step_deg": [30, 60]}}, "moves"),
    ({"description": "no_such_arm"}, "description"),
])
def test_a_bad_spec_is_refused_naming_the_field(change, field):
    with pytest.raises(SpecError) as e:
        expand(parse_spec({**SMALL, **change}, "small.yaml"))    # (bands no move fits: found drawing)
    assert f"small.yaml: {field}:" in str(e.value)


def test_the_command_refuses_a_bad_spec_before_it_runs(tmp_path, capsys):
    from gravsnake_control.app.cli import main
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({**SMALL, "laws": {"fast": {"rates_hz": [100], "plant": "wobbly"}}}))
    assert main(["campaign", str(bad), "--results", str(tmp_path / "r")]) == 2
    assert "laws.fast.plant: 'wobbly' must be one of" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()
    assert main(["campaign"]) == 2
    with pytest.raises(SystemExit):
        main(["campaign", str(bad), "--workers", "0"])


def test_a_report_of_a_folder_without_results_is_refused(tmp_path, capsys):
    from gravsnake_control.app.cli import EXIT_USAGE, main
    assert main(["campaign", "faults", "--report", str(tmp_path)]) == EXIT_USAGE
    err = capsys.readouterr().err
    assert f"--report {tmp_path}: no campaign results there" in err and "Traceback" not in err


def test_the_shipped_specs_load_and_expand_to_keyed_tasks():
    bench = load_spec("bench")
    tasks = expand(bench)
    # 2 seeds x 50 moves x (paper, precise at 500 Hz; fast at 500, 250, 100 Hz)
    assert len(tasks) == 2 * 50 * 5
    assert len({t["key"] for t in tasks}) == len(tasks)
    assert [t["key"] for t in expand(load_spec("bench"))] == [t["key"] for t in tasks]   # stable
    fast = [t for t in tasks if t["law"] == "fast"]
    assert all(t["perturbed"] and t["dA"] == t["dalpha"] == 0.0 for t in fast)
    faults = expand(load_spec("faults"))
    assert {t["fault"]["kind"] for t in faults} >= {"samples_withheld", "brake_fails_release", "brake_fails_engage",
                                                    "brake_slips", "samples_lost", "samples_delayed",
                                                    "controller_stops"}
    assert bench.with_moves(7).only(laws=["fast"], rates=[500.0]).moves["count"] == 7


# --------------------------------------------------------------------- clusters and tables
@CLUSTER
def test_the_same_table_on_a_local_cluster_and_on_an_external_one(small_spec, reference, external,
                                                                               tmp_path, capsys):
    from gravsnake_control.app.cli import main
    _, rows = reference
    assert [r["key"] for r in rows] == sorted(t["key"] for t in expand(small_spec))
    assert all(r["status"] == "done" and r["outcome"] == "SUCCESSFUL" for r in rows)
    address, _, _ = external
    code = main(["campaign", small_spec.path, "--results", str(tmp_path), "--scheduler", address, "--no-progress"])
    assert code == 0, capsys.readouterr().out
    assert runner.comparable(runner.read_table(tmp_path)) == rows     # (in this process: the replay's test)
    assert "small: 4 tasks, 0 already done, 4 run (0 errors, 0 lost)" in capsys.readouterr().out


@CLUSTER
def test_a_worker_killed_mid_campaign_loses_no_task(small_spec, reference, external, tmp_path):
    """A worker is killed (SIGKILL) while it runs a task, held there until then; the task runs
    again on the other worker and the table is the reference's."""
    address, client, procs = external
    held = sorted(t["key"] for t in expand(small_spec))[0]
    sync = tmp_path / "sync"
    sync.mkdir()
    by_pid = {p.pid: name for name, p in procs.items()}
    killed = {}

    def kill_the_holding_worker(row):
        if killed:
            return
        started = until(lambda: list(sync.glob("started-*")), 60, "the held task starting")
        pid = int(started[0].name.split("-")[1])
        killed["address"] = next(w for w, i in client.scheduler_info()["workers"].items() if i["name"] == by_pid[pid])
        procs[by_pid[pid]].send_signal(signal.SIGKILL)
        (sync / "go").touch()

    run = runner.run_campaign(small_spec, tmp_path / "results", client=client, progress=False,
                              on_row=kill_the_holding_worker, task_fn=_HoldsOn(held, sync))
    assert (run.executed, run.errors, run.lost) == (4, 0, 0)
    rows = runner.read_table(tmp_path / "results")
    assert {r["key"]: r for r in rows}[held]["worker"] not in ("", killed["address"])
    assert runner.comparable(rows) == reference[1]


@CLUSTER
def test_a_rerun_after_an_interruption_runs_only_the_missing_tasks(small_spec, reference, local, tmp_path):
    seen = []

    def interrupt(row):
        seen.append(row["key"])
        if len(seen) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        runner.run_campaign(small_spec, tmp_path, client=local, progress=False, flush_every=0.0, on_row=interrupt)
    on_disk = runner.read_rows(tmp_path)
    assert sorted(on_disk) == sorted(seen)          # every row received was written before the stop
    run = runner.run_campaign(small_spec, tmp_path, client=local, progress=False)
    assert (run.skipped, run.executed) == (2, 2)
    assert runner.comparable(runner.read_table(tmp_path)) == reference[1]
    again = runner.run_campaign(small_spec, tmp_path, client=local, progress=False)
    assert (again.skipped, again.executed) == (4, 0)


@CLUSTER
def test_the_report_the_replay_and_a_missed_target(small_spec, reference, tmp_path, capsys):
    from gravsnake_control.app.cli import main
    results, rows = reference
    assert main(["campaign", "--report", str(results)]) == 0
    out = capsys.readouterr().out
    assert "# Campaign small: PASS" in out and "| final_error_deg | fast 100 Hz |" in out
    for name in ("ratio", "error", "tilt"):
        assert (results / "report" / f"{name}.png").stat().st_size > 5000
    key = rows[0]["key"]
    assert f"--replay {key}" in (results / "report" / "summary.md").read_text()
    assert main(["campaign", small_spec.path, "--results", str(results), "--replay", key]) == 0
    assert "same as the stored row" in capsys.readouterr().out
    # the same rows held to a target they miss: the verdict fails, naming the rows
    strict = parse_spec({**SMALL, "targets": {"fast": {"ratio_max": 1.0, "final_error_deg": 0.1}}}, "strict.yaml")
    vs = {(v.group, v.target): v for v in verdicts(strict, runner.read_table(results))}
    assert not vs["fast 100 Hz", "ratio_max"].passed and "2 miss" in vs["fast 100 Hz", "ratio_max"].detail
    assert vs["fast 100 Hz", "final_error_deg"].passed and vs["tasks", "every task done"].passed


@CLUSTER
def test_the_plant_level_fault_spec_ends_every_fault_safe(local, tmp_path):
    spec = load_spec("faults")
    run = runner.run_campaign(spec, tmp_path, client=local, progress=False)
    rows = runner.read_table(tmp_path)
    assert (run.executed, run.errors, run.lost) == (len(spec.faults), 0, 0)
    assert all(r["safe"] and math.isfinite(r["until_safe"]) for r in rows), [(r["fault"], r["ended"]) for r in rows]
    by = {r["fault_kind"]: r for r in rows}
    assert by["samples_withheld"]["outcome"] == "STALE_JOINT_STATES" and by["samples_withheld"]["until_safe"] < 0.5
    assert by["brake_fails_release"]["until_safe"] == 0.0 and by["brake_fails_release"]["excursion"] == 0.0
    assert by["brake_slips"]["outcome"] == "BRAKE_FAULT"
    assert by["controller_stops"]["outcome"] == "UNANSWERED" and by["controller_stops"]["until_safe"] < 1.0
    assert by["samples_lost"]["success"] and abs(by["samples_lost"]["final_error"]) < math.radians(0.1)
    text, ok = summary(spec, rows, tmp_path)
    assert ok, text
    for f in spec.faults:
        assert f"| {f['name']} | fast 100 Hz | " in text


@CLUSTER
def test_a_task_that_kills_its_worker_twice_is_reported_lost(small_spec, local, tmp_path):
    victim = sorted(t["key"] for t in expand(small_spec))[0]
    run = runner.run_campaign(small_spec, tmp_path, client=local, progress=False, task_fn=_DiesOn(victim))
    rows = {r["key"]: r for r in runner.read_table(tmp_path)}
    assert (run.executed, run.lost) == (4, 1), [(k, r["status"], r["error"][:300]) for k, r in rows.items()]
    assert rows[victim]["status"] == "lost" and "KilledWorker" in rows[victim]["error"]
    assert all(r["status"] == "done" for k, r in rows.items() if k != victim)
    again = runner.run_campaign(small_spec, tmp_path, client=local, progress=False)   # a rerun tries it anew
    assert (again.skipped, again.executed, again.lost) == (3, 1, 0)


class _HoldsOn:
    """A task function that, on one task, says so (a file naming its process) and waits there
    until the test lets it go (a file ``go``); it runs every task with run_task."""

    def __init__(self, key: str, folder: Path):
        self.key, self.folder = key, folder

    def __call__(self, task: dict) -> dict:
        if task["key"] == self.key and not (self.folder / "go").exists():
            (self.folder / f"started-{os.getpid()}").touch()
            until(lambda: (self.folder / "go").exists(), 120, "the test letting the held task go")
        return run_task(task)


class _DiesOn:
    """A task function whose worker process dies on one task (as on a segfault); the others run."""

    def __init__(self, key: str):
        self.key = key

    def __call__(self, task: dict) -> dict:
        if task["key"] == self.key:
            os._exit(1)
        return run_task(task)
