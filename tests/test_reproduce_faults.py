"""Faults and concurrency of `mtfactors reproduce`, with real processes:
two `reproduce` processes on one --out (the second refuses while the first holds
the lock; a dead holder's lock does not block), a Dask worker or a local worker killed mid-job (the
job runs again, the results are a clean run's), a write failing mid-run (no
partial job file, one line on stderr, the rerun completes with a clean run's
results) and a damaged job file found at resume (moved aside, the job runs again)."""

import csv
import errno
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from mtfactors import _rundir
from mtfactors._rundir import LOCK_FILE, RunLockedError
from mtfactors.cli import main
from mtfactors.experiments import make_jobs, reproduce, resolve_config
from mtfactors.experiments.grid import job_name
from mtfactors.experiments.store import RunDirectory

CONFIG = resolve_config("tiny")
N_JOBS = len(make_jobs(CONFIG))
TIMING = ("seconds", "shared_seconds", "fqi_seconds")
COMMAND = [sys.executable, "-m", "mtfactors.cli", "reproduce", "--preset", "tiny", "--quiet", "--workers", "1"]
JOB = {"kind": "types", "size": 400, "trial": 1}
RESULT = {"rows": [{"method": "types", "size": 400, "trial": 1, "n_components": 2, "ridge": 0.1, "seconds": 0.5}],
          "arrays": {"coassignment": np.eye(3)}, "seconds": 0.5}


def _runs(directory):
    """runs.csv without its timing columns."""
    with open(os.path.join(directory, "runs.csv"), newline="") as handle:
        return [{k: v for k, v in row.items() if k not in TIMING} for row in csv.DictReader(handle)]


def _job_files(directory):
    jobs = os.path.join(directory, "jobs")
    return {name: open(os.path.join(jobs, name), "rb").read() for name in os.listdir(jobs) if name.endswith(".npz")}


def _holder(directory):
    try:
        return json.loads((directory / LOCK_FILE).read_text())["pid"]
    except (OSError, ValueError, KeyError):
        return None


def _wait(condition, seconds, what):
    deadline = time.monotonic() + seconds
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    """A clean run by a real `mtfactors reproduce` process (the first), with a
    second one started on the same --out while the first holds the lock."""
    directory = tmp_path_factory.mktemp("clean") / "run"
    first = subprocess.Popen(COMMAND + ["--out", str(directory)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True)
    try:
        _wait(lambda: _holder(directory) == first.pid or first.poll() is not None, 60, "the first to lock")
        second = subprocess.run(COMMAND + ["--out", str(directory)], capture_output=True, text=True, timeout=120)
        first_was_running = first.poll() is None
        out, err = first.communicate(timeout=300)
    finally:
        if first.poll() is None:
            first.kill()
            first.wait()
    return {"directory": directory, "first": first, "first_was_running": first_was_running, "first_err": err,
            "second": second}


@pytest.mark.slow
def test_a_second_reproduce_on_the_same_out_refuses_while_the_first_runs(clean, capsys):
    directory, first, second = clean["directory"], clean["first"], clean["second"]
    assert clean["first_was_running"] and first.returncode == 0, clean["first_err"]
    assert second.returncode == 2
    assert second.stderr == (f"mtfactors reproduce: error: another reproduce run (pid {first.pid}) is writing "
                             f"{directory}; wait for it or write to another directory\n")
    assert len(_job_files(directory)) == N_JOBS and (directory / "report.md").exists()
    assert not (directory / LOCK_FILE).exists()  # released
    # Re-rendering a finished run takes the lock too.
    with RunDirectory(directory, CONFIG, lock=True):
        before = _job_files(directory), (directory / "runs.csv").stat().st_mtime_ns
        assert main(["reproduce", "--preset", "tiny", "--out", str(directory), "--quiet"]) == 2
        assert (_job_files(directory), (directory / "runs.csv").stat().st_mtime_ns) == before
    error = capsys.readouterr().err
    assert error == f"mtfactors reproduce: error: another reproduce run (pid {os.getpid()}) is writing {directory}; " \
                    "wait for it or write to another directory\n"


def test_the_lock_of_a_killed_holder_does_not_block(tmp_path):
    directory = tmp_path / "run"
    code = ("import sys, time; from mtfactors.experiments import resolve_config; "
            "from mtfactors.experiments.store import RunDirectory; "
            f"d = RunDirectory({str(directory)!r}, resolve_config('tiny'), lock=True); "
            "print('locked', flush=True); time.sleep(120)")
    holder = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline() == "locked\n"
        with pytest.raises(RunLockedError,
                           match=rf"another reproduce run \(pid {holder.pid}\) is writing {directory};"):
            RunDirectory(directory, CONFIG, lock=True)
        assert RunDirectory(directory, CONFIG).load(JOB) is None  # readers need no lock
        (directory / "jobs" / "tmpkilled.npz.tmp").write_bytes(b"half a job")  # as a killed write leaves it
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    assert _holder(directory) == holder.pid  # its record is still there, but the kernel released its flock
    with RunDirectory(directory, CONFIG, lock=True) as run:
        assert run.locked and _holder(directory) == os.getpid()
        assert os.listdir(directory / "jobs") == []  # the killed write's temporary file is gone
    assert sorted(os.listdir(directory)) == ["config.json", "jobs"]  # the lock file goes on release
    # Released on any exit, KeyboardInterrupt included.
    with pytest.raises(KeyboardInterrupt), RunDirectory(directory, CONFIG, lock=True):
        raise KeyboardInterrupt
    RunDirectory(directory, CONFIG, lock=True).close()
    # A directory of other files gets no lock file.
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="not empty and not a reproduce run"):
        RunDirectory(tmp_path / "other", CONFIG, lock=True)
    assert os.listdir(tmp_path / "other") == ["notes.txt"]


def test_the_lock_without_fcntl_is_an_exclusive_file_taken_over_from_a_dead_holder(tmp_path, monkeypatch):
    monkeypatch.setattr(_rundir, "fcntl", None)
    directory = tmp_path / "run"
    run = RunDirectory(directory, CONFIG, lock=True)
    assert _holder(directory) == os.getpid()
    with pytest.raises(RunLockedError, match=rf"\(pid {os.getpid()}\)"):
        RunDirectory(directory, CONFIG, lock=True)
    run.close()
    assert not (directory / LOCK_FILE).exists()
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    (directory / LOCK_FILE).write_text(json.dumps({"pid": gone.pid, "host": _rundir.socket.gethostname()}))
    with RunDirectory(directory, CONFIG, lock=True):  # its holder is dead: taken over
        assert _holder(directory) == os.getpid()
    (directory / LOCK_FILE).write_text(json.dumps({"pid": 1, "host": "elsewhere"}))
    with pytest.raises(RunLockedError, match=r"\(pid 1 on elsewhere\)"):  # cannot tell: refused
        RunDirectory(directory, CONFIG, lock=True)


def _half_then_disk_full(real):
    def savez(handle, *args, **arrays):
        whole = io.BytesIO()
        real(whole, *args, **arrays)
        handle.write(whole.getvalue()[: len(whole.getvalue()) // 2])
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    return savez


def _failing_fsync(fd):
    raise OSError(errno.EIO, os.strerror(errno.EIO))


def test_a_failed_write_leaves_no_partial_job_file(tmp_path, monkeypatch):
    run = RunDirectory(tmp_path, CONFIG, lock=True)
    path = run.job_path(JOB)
    with monkeypatch.context() as patch:
        patch.setattr(np, "savez", _half_then_disk_full(np.savez))
        with pytest.raises(OSError, match=rf"^{path}: could not save the result of job types-s00400-t001: "
                                          r"disk full \(No space left on device\); no partial file is left") as error:
            run.save(JOB, RESULT)
        assert error.value.errno == errno.ENOSPC
    assert os.listdir(run.jobs_path) == [] and run.load(JOB) is None
    with monkeypatch.context() as patch:  # the data written, but not to the disk (NFS, a failing disk)
        patch.setattr(os, "fsync", _failing_fsync)
        with pytest.raises(OSError, match=rf"^{path}: could not save .*: Input/output error;"):
            run.save(JOB, RESULT)
    assert os.listdir(run.jobs_path) == []
    run.save(JOB, RESULT)
    assert run.load(JOB)["rows"] == RESULT["rows"] and os.listdir(run.jobs_path) == [path.name]
    run.close()
    # A real failed write of the kernel (a file-size limit: EFBIG) in a real process.
    code = ("import resource, numpy as np; from mtfactors.experiments import resolve_config; "
            "from mtfactors.experiments.store import RunDirectory; "
            f"run = RunDirectory({str(tmp_path)!r}, resolve_config('tiny'), lock=True); "
            "resource.setrlimit(resource.RLIMIT_FSIZE, (20000, 20000)); "
            "run.save({'kind': 'types', 'size': 400, 'trial': 0}, "
            "{'rows': [], 'seconds': 0.0, 'arrays': {'x': np.arange(10000.0)}})")
    limited = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert limited.returncode == 1 and "types-s00400-t000.npz: could not save the result of job types-s00400-t000: " \
        "File too large; no partial file is left" in limited.stderr.splitlines()[-1]
    assert os.listdir(run.jobs_path) == [path.name]


DISK_FULL_AT_TYPES = """
import errno, io, os, sys
import numpy as np
real = np.savez
def savez(handle, *args, **arrays):  # the disk fills up halfway through the first types job
    if '"kind": "types"' in str(arrays.get("__meta__")):
        whole = io.BytesIO()
        real(whole, *args, **arrays)
        handle.write(whole.getvalue()[: len(whole.getvalue()) // 2])
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    return real(handle, *args, **arrays)
np.savez = savez
from mtfactors.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.slow
def test_a_disk_full_mid_run_stops_cleanly_and_the_rerun_completes(clean, tmp_path):
    directory = tmp_path / "full"
    arguments = COMMAND[3:] + ["--out", str(directory)]
    full = subprocess.run([sys.executable, "-c", DISK_FULL_AT_TYPES] + arguments, capture_output=True, text=True,
                          timeout=300)
    path = directory / "jobs" / "types-s00300-t000.npz"
    assert full.returncode == 2
    assert full.stderr == (f"mtfactors reproduce: error: {path}: could not save the result of job types-s00300-t000: "
                           "disk full (No space left on device); no partial file is left and the jobs finished "
                           "before are kept; run the same command again to resume\n")
    finished = _job_files(directory)
    assert sorted(os.listdir(directory / "jobs")) == sorted(finished)  # no temporary file
    assert sorted(finished) == sorted(f"{job_name(job)}.npz" for job in make_jobs(CONFIG) if job["kind"] == "trial")
    assert not (directory / "runs.csv").exists()
    again = subprocess.run([sys.executable, "-m", "mtfactors.cli"] + arguments, capture_output=True, text=True,
                           timeout=300)
    assert again.returncode == 0, again.stderr
    assert f"({N_JOBS - len(finished)} run, {len(finished)} already done)" in again.stdout
    after = _job_files(directory)
    assert len(after) == N_JOBS and all(after[name] == finished[name] for name in finished)
    assert _runs(directory) == _runs(clean["directory"])


@pytest.mark.slow
def test_a_damaged_job_file_is_moved_aside_and_its_job_runs_again(clean, tmp_path):
    directory = tmp_path / "damaged"
    shutil.copytree(clean["directory"], directory)
    damaged = directory / "jobs" / "types-s00300-t001.npz"
    whole = damaged.read_bytes()
    damaged.write_bytes(whole[: len(whole) // 2])  # truncated (a bad copy, a failing disk)
    job = {"kind": "types", "size": 300, "trial": 1}
    with pytest.raises(ValueError, match="a damaged job file: reproduce with the same --out moves it aside"):
        RunDirectory(directory, CONFIG).load(job)  # a reader refuses it
    (directory / "jobs" / "tmpkilled.npz.tmp").write_bytes(b"half")
    stream = io.StringIO()
    summary = reproduce(CONFIG, directory, workers=1, quiet=True, stream=stream)
    assert summary["ran"] == 1 and summary["skipped"] == N_JOBS - 1
    aside = damaged.with_name(damaged.name + ".corrupt")
    assert aside.read_bytes() == whole[: len(whole) // 2]
    assert f"a damaged (unreadable) job file moved aside to {aside}; its job runs again" in stream.getvalue()
    assert sorted(os.listdir(directory / "jobs")) == sorted([aside.name] + list(_job_files(directory)))
    assert _runs(directory) == _runs(clean["directory"])
    figure5 = "fig5_coassignment.csv"
    assert (directory / figure5).read_bytes() == (clean["directory"] / figure5).read_bytes()
    # A readable file of another job is still refused, not moved aside.
    os.replace(directory / "jobs" / "types-s00300-t000.npz", damaged)
    with pytest.raises(ValueError, match="result of another job"):
        reproduce(CONFIG, directory, workers=1, quiet=True)


@pytest.mark.slow
def test_a_killed_dask_worker_mid_job_gives_the_clean_results(clean, tmp_path):
    distributed = pytest.importorskip("distributed")
    import dask

    assert dask.config.get("distributed.scheduler.allowed-failures") >= 1  # the scheduler retries a job once at least
    kills, errors = [], []
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None,
                                  memory_limit="2GiB") as cluster, distributed.Client(cluster) as client:
        scheduler = cluster.scheduler
        # a lambda, pickled by value: the workers cannot import this test module
        executing = lambda dask_worker: (os.getpid(), [str(task.key) for task in dask_worker.state.executing])  # noqa: E731

        def kill_a_running_trial(spared):
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline:
                try:
                    running = client.run(executing, on_error="return")
                except Exception:  # the worker is restarting
                    running = {}
                for pid, keys in (value for value in running.values() if isinstance(value, tuple)):
                    trials = [key for key in keys if "-trial-" in key]
                    if trials and pid not in spared:
                        time.sleep(0.2)  # mid-job
                        os.kill(pid, signal.SIGKILL)
                        kills.append((pid, trials[0]))
                        return pid, trials[0]
                time.sleep(0.05)
            raise AssertionError("no trial job ran")

        def killer():
            try:
                pid, key = kill_a_running_trial(set())
                # The scheduler's own retry (allowed-failures): the job is rescheduled, not failed.
                _wait(lambda: key in scheduler.tasks and scheduler.tasks[key].suspicious == 1, 60, "the rescheduling")
                # Then a scheduler that gives up at once (KilledWorker): execute resubmits the job.
                scheduler.allowed_failures = 0
                kill_a_running_trial({pid})
            except BaseException as error:  # noqa: BLE001 - reported by the test's thread
                errors.append(error)

        thread = threading.Thread(target=killer, daemon=True)
        thread.start()
        stream = io.StringIO()
        summary = reproduce(CONFIG, tmp_path / "dask", scheduler=client, quiet=True, stream=stream)
        thread.join(30)
        alive = set(client.run(os.getpid).values())
    assert not errors, errors
    assert len(kills) == 2 and not alive & {pid for pid, _ in kills}
    assert summary["ran"] == N_JOBS
    retried = kills[1][1].removeprefix("mtfactors-").rsplit("-", 1)[0]
    assert f"job {retried}: its worker died (killed, or out of memory); running it again (1 of 2)" in stream.getvalue()
    assert _runs(tmp_path / "dask") == _runs(clean["directory"])
    figure5 = "fig5_coassignment.csv"
    assert (tmp_path / "dask" / figure5).read_bytes() == (clean["directory"] / figure5).read_bytes()
    assert sorted(_job_files(tmp_path / "dask")) == sorted(f"{job_name(j)}.npz" for j in make_jobs(CONFIG))


@pytest.mark.slow
def test_a_killed_local_worker_gives_the_clean_results(clean, tmp_path):
    # A local worker SIGKILLed after the first job is saved breaks the process pool; the unfinished jobs run
    # again on a new pool, and the results are a clean run's.
    import multiprocessing

    directory = tmp_path / "local"
    kills, errors = [], []

    def killer():
        try:
            _wait(lambda: (directory / "jobs").is_dir() and any((directory / "jobs").glob("*.npz")), 240,
                  "the first job file")
            children = multiprocessing.active_children()
            assert children, "no worker process"
            os.kill(children[0].pid, signal.SIGKILL)
            kills.append(children[0].pid)
        except BaseException as error:  # noqa: BLE001 - reported by the test's thread
            errors.append(error)

    thread = threading.Thread(target=killer, daemon=True)
    thread.start()
    stream = io.StringIO()
    summary = reproduce(CONFIG, directory, workers=2, quiet=True, stream=stream)
    thread.join(30)
    assert not errors, errors
    assert len(kills) == 1
    assert "a worker process died (killed, or out of memory); running the" in stream.getvalue()
    assert "unfinished jobs again on new workers (1 of 2)" in stream.getvalue()
    assert summary["ran"] == N_JOBS
    assert _runs(directory) == _runs(clean["directory"])
    assert sorted(_job_files(directory)) == sorted(f"{job_name(j)}.npz" for j in make_jobs(CONFIG))


def test_a_local_pool_that_keeps_breaking_is_a_job_error(monkeypatch):
    # Every pool breaks at once: after killed_retries new pools, JobError names the count; no job is yielded.
    from concurrent.futures.process import BrokenProcessPool

    from mtfactors.experiments import backends

    class BrokenPool:
        created = 0

        def __init__(self, *args, **kwargs):
            BrokenPool.created += 1

        def submit(self, *args, **kwargs):
            import concurrent.futures

            future = concurrent.futures.Future()
            future.set_exception(BrokenProcessPool("a child process terminated abruptly"))
            return future

        def shutdown(self, wait=True, cancel_futures=False):
            pass

    monkeypatch.setattr("concurrent.futures.ProcessPoolExecutor", BrokenPool)
    lines = []
    with pytest.raises(backends.JobError, match=r"a worker process died \(killed, or out of memory\) 3 times with "
                                                r"2 jobs unfinished"):
        list(backends.execute(make_jobs(CONFIG)[:2], CONFIG, 2, None, log=lines.append))
    assert BrokenPool.created == 3
    assert lines == [f"a worker process died (killed, or out of memory); running the 2 unfinished jobs again on new "
                     f"workers ({k} of 2)" for k in (1, 2)]


def test_the_process_pool_still_lists_its_workers_where_an_interrupted_run_stops_them():
    # backends.execute terminates the jobs in flight of an interrupted run through the pool's _processes, the
    # one way concurrent.futures offers; if a Python drops it, an interrupt would wait for the jobs to finish
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=1) as pool:
        pool.submit(int, 1).result()
        processes = getattr(pool, "_processes", None)
        assert isinstance(processes, dict) and processes and all(hasattr(p, "terminate") for p in processes.values())
