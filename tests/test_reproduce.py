"""`mtfactors reproduce` end to end on the tiny preset: outputs, resuming after
a kill, and identical results serially, in local processes and on a Dask
LocalCluster."""

import csv
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from mtfactors.cli import main
from mtfactors.experiments import make_jobs, reproduce, resolve_config
from mtfactors.experiments.grid import job_name
from mtfactors.experiments.report import FILES, RUN_COLUMNS

pytestmark = pytest.mark.slow  # about a minute in all: runs of the tiny preset, serial, killed, on Dask

CONFIG = resolve_config("tiny")
N_JOBS = len(make_jobs(CONFIG))
TIMING = ("seconds", "shared_seconds", "fqi_seconds")


def _runs(directory):
    """runs.csv without its timing columns (the only ones that may differ
    between two runs of the same configuration)."""
    with open(os.path.join(directory, "runs.csv"), newline="") as handle:
        return [{k: v for k, v in row.items() if k not in TIMING} for row in csv.DictReader(handle)]


def _job_files(directory):
    jobs = os.path.join(directory, "jobs")
    return {name: (os.stat(os.path.join(jobs, name)).st_mtime_ns, open(os.path.join(jobs, name), "rb").read())
            for name in os.listdir(jobs) if name.endswith(".npz")}


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    directory = tmp_path_factory.mktemp("serial")
    summary = reproduce(CONFIG, directory, workers=1, quiet=True)
    return directory, summary


def test_outputs_exist_with_sane_values(serial):
    directory, summary = serial
    assert summary["jobs"] == N_JOBS and summary["ran"] == N_JOBS and summary["skipped"] == 0
    for name in FILES:
        assert (directory / name).stat().st_size > 0, name
    grid = CONFIG["grid"]
    with open(directory / "runs.csv", newline="") as handle:
        reader = csv.DictReader(handle)
        assert tuple(reader.fieldnames) == RUN_COLUMNS
        rows = list(reader)
    per_trial = len(grid["sizes"]) * len(grid["methods"]) + 2  # + True-Model + Random
    assert len(rows) == grid["trials"] * per_trial
    for row in rows:
        assert np.isfinite(float(row["value"])) and 0.0 <= float(row["success"]) <= 1.0
        assert 1 <= float(row["mean_length"]) <= CONFIG["evaluation"]["max_steps"]
        # the value of an episode lies between the shore's -1 and the goal's +10
        assert -1.0 <= float(row["value"]) <= 10.0
        if row["method"] == "mt":
            assert int(row["n_components"]) in CONFIG["selection"]["n_components"]
        if row["method"] in ("mt", "st"):
            assert float(row["ridge"]) in CONFIG["selection"]["ridge"]
    assert {row["method"] for row in rows} == {"mt", "st", "plain-fqi", "true-model", "random"}
    with open(directory / "summary.csv", newline="") as handle:
        summary_rows = list(csv.DictReader(handle))
    mt_rows = [row for row in summary_rows if row["method"] == "mt"]
    assert [int(row["size"]) for row in mt_rows] == grid["sizes"]
    assert all(row["p_mt_vs_st"] != "" and row["p_mt_vs_plain"] != "" for row in mt_rows)
    matrix = np.loadtxt(directory / "fig5_coassignment.csv", delimiter=",", skiprows=1)
    assert matrix.shape == (40, 40) and np.allclose(matrix, matrix.T) and np.allclose(np.diag(matrix), 1.0)
    assert matrix.min() >= 0.0 and matrix.max() <= 1.0
    record = json.loads((directory / "config.json").read_text())
    assert record["config"] == CONFIG and record["seed"] == CONFIG["seed"] and record["versions"]["mtfactors"]
    text = (directory / "report.md").read_text()
    assert "## The paper's claims and this run" in text and "True-Model: value 1.8, success 95%" in text


def test_the_same_command_again_runs_nothing(serial, capsys):
    directory, _ = serial
    before = _job_files(directory)
    assert main(["reproduce", "--preset", "tiny", "--out", str(directory), "--quiet"]) == 0
    assert f"({0} run, {N_JOBS} already done)" in capsys.readouterr().out
    assert _job_files(directory) == before


def test_another_configuration_is_refused_naming_the_options_and_what_to_do(serial, capsys, tmp_path):
    directory, _ = serial
    assert main(["reproduce", "--preset", "tiny", "--out", str(directory), "--episodes", "9"]) == 2
    error = capsys.readouterr().err.strip()
    assert "holds a reproduce run with another configuration (--episodes: 3 there, 9 now); use another --out, or " \
           "that run's settings" in error and "\n" not in error
    from mtfactors.experiments.config import preset_toml

    mine = tmp_path / "mine.toml"  # the tiny preset, every key named, with one changed
    mine.write_text(preset_toml(CONFIG).replace("n_samples = 1000", "n_samples = 999"))
    assert main(["reproduce", "--preset", str(mine), "--out", str(directory), "--trials", "1"]) == 2
    error = capsys.readouterr().err
    assert "the preset's fitted_q.n_samples: 1000 there, 999 now" in error and "--trials: 2 there, 1 now" in error
    # a learn run's directory is named as such, and the reverse
    assert main(["learn", "--out", str(directory), "--rounds", "0", "--quiet"]) == 2
    assert f"{directory} holds a reproduce run, not a learn run; write to another directory" in capsys.readouterr().err


def test_a_larger_trials_or_a_new_size_extends_a_finished_run_keeping_every_job_file(serial, tmp_path, capsys):
    import shutil

    source, _ = serial
    directory = tmp_path / "extended"
    shutil.copytree(source, directory)
    before = _job_files(directory)
    assert main(["reproduce", "--preset", "tiny", "--out", str(directory), "--trials", "3", "--sizes", "200,300,400",
                 "--quiet"]) == 0
    after = _job_files(directory)
    assert {name: after[name] for name in before} == before  # every finished job file byte for byte, untouched
    extended = resolve_config("tiny", trials=3, sizes=[200, 300, 400])
    assert len(after) == len(make_jobs(extended)) > len(before)
    assert f"({len(after) - len(before)} run, {len(before)} already done)" in capsys.readouterr().out
    record = json.loads((directory / "config.json").read_text())
    assert record["config"] == extended and len(record["digests"]) == 2 and "extended" in record
    # the result equals a run made with the larger grid from the start, outside the timing columns
    fresh = tmp_path / "fresh"
    reproduce(extended, fresh, workers=1, quiet=True)
    assert _runs(directory) == _runs(fresh)
    # fewer trials than the run has is another configuration
    assert main(["reproduce", "--preset", "tiny", "--out", str(directory), "--trials", "2",
                 "--sizes", "200,300,400"]) == 2
    assert "--trials: 3 there, 2 now" in capsys.readouterr().err


def test_show_preset_prints_a_preset_that_resolves_to_the_same_configuration(capsys, tmp_path):
    import sys

    from mtfactors._rundir import config_digest

    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover - Python 3.10
        import tomli as tomllib
    for name in ("tiny", "quick", "beyond"):
        assert main(["reproduce", "--show-preset", name]) == 0
        text = capsys.readouterr().out
        (tmp_path / f"{name}.toml").write_text(text)
        assert config_digest(resolve_config(tmp_path / f"{name}.toml")) == config_digest(resolve_config(name))
        assert set(tomllib.loads(text)) == {"name", "seed", "grid", "evaluation", "selection", "fitted_q",
                                            "mt_factors", "lookahead", "types", "beyond"}
    assert main(["reproduce", "--preset", "tiny"]) == 2
    assert "--out is required" in capsys.readouterr().err


def test_the_run_records_its_presets_file(tmp_path):
    mine = tmp_path / "mine.toml"
    mine.write_text('name = "mine"\n[grid]\nsizes = [200]\ntrials = 1\nmethods = ["mt", "st"]\nbaselines = []\n'
                    '[fitted_q]\nn_samples = 800\nn_iterations = 2\nn_estimators = 2\nmin_samples_leaf = [5]\n'
                    '[evaluation]\nepisodes = 2\nmax_steps = 10\n[selection]\nridge = [0.1]\nn_components = [2]\n'
                    '[mt_factors]\nn_gibbs_samples = 2\nmax_iter = 2\nn_init = 1\n[types]\nruns = 0\n')
    assert main(["reproduce", "--preset", str(mine), "--out", str(tmp_path / "run"), "--workers", "1",
                 "--quiet"]) == 0
    record = json.loads((tmp_path / "run" / "config.json").read_text())
    assert record["preset"] == str(mine) and record["kind"] == "reproduce run" and record["config"]["name"] == "mine"
    report = (tmp_path / "run" / "report.md").read_text()
    assert f"preset `mine` (file `{mine}`)" in report
    assert "Sizes [200], 1 trial each, 2 evaluation episodes of at most 10 steps" in report  # counts in the singular
    with open(tmp_path / "run" / "summary.csv", newline="") as handle:  # one trial: no t-test, an empty cell
        rows = {row["method"]: row for row in csv.DictReader(handle)}
    assert set(rows) == {"mt", "st"} and rows["mt"]["p_mt_vs_st"] == "" and rows["mt"]["p_mt_vs_plain"] == ""


def test_killed_run_resumes_without_redoing_finished_jobs(serial, tmp_path):
    directory = tmp_path / "killed"
    command = [sys.executable, "-m", "mtfactors.cli", "reproduce", "--preset", "tiny", "--out", str(directory),
               "--quiet"]
    process = subprocess.Popen(command + ["--workers", "1"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline and process.poll() is None:
            if (directory / "jobs").is_dir() and any(n.endswith(".npz") for n in os.listdir(directory / "jobs")):
                break
            time.sleep(0.02)
        process.send_signal(signal.SIGKILL)
    finally:
        process.wait()
    assert process.returncode == -signal.SIGKILL, process.stderr.read().decode()
    finished = _job_files(directory)
    assert 1 <= len(finished) < N_JOBS
    assert not (directory / "runs.csv").exists()
    # Resume in two local processes: the finished jobs are kept as they are.
    resumed = subprocess.run(command + ["--workers", "2"], capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    assert f"({N_JOBS - len(finished)} run, {len(finished)} already done)" in resumed.stdout
    after = _job_files(directory)
    assert len(after) == N_JOBS and all(after[name] == finished[name] for name in finished)
    assert _runs(directory) == _runs(serial[0])


def test_local_dask_cluster_gives_the_serial_results(serial, tmp_path):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  memory_limit="2GiB") as cluster, distributed.Client(cluster) as client:
        summary = reproduce(CONFIG, tmp_path / "dask", scheduler=client, quiet=True)
        workers = {worker for worker in client.run(os.getpid).values()}
    assert summary["ran"] == N_JOBS and len(workers) == 2
    assert _runs(tmp_path / "dask") == _runs(serial[0])
    figure5 = "fig5_coassignment.csv"
    assert (tmp_path / "dask" / figure5).read_bytes() == (serial[0] / figure5).read_bytes()
    assert sorted(_job_files(tmp_path / "dask")) == sorted(f"{job_name(j)}.npz" for j in make_jobs(CONFIG))
