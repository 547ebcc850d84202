"""Two tuning workers share one study in a throwaway PostgreSQL server; one is killed (SIGKILL) in
the middle of a trial. Its trial must end FAIL once the grace period passes without a heartbeat
(and not before: while the worker lives its trial stays RUNNING), the surviving worker must run a
retry of it (same parameters) to COMPLETE, and the study must reach the requested number of
completed trials.

The surviving worker runs the project's real objective (a2c, one seed, 8 episodes: about half a
second a trial). The doomed worker draws its parameters from the real search space, writes a
marker file and then waits forever, so the kill always lands inside its trial.

Needs PostgreSQL's server binaries (initdb, pg_ctl) and psycopg2: skipped without them, a failure
under CI (CI=true), where .ci/run installs PostgreSQL. Run as root, the server runs as ``nobody``
(postgres refuses root). It listens only on a unix socket in its own temporary folder, so it
takes no TCP port and cannot collide with another server.
"""

from __future__ import annotations

import datetime
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

METHOD = "a2c"
STUDY = "ttdrake-postgres-kill"
N_COMPLETE = 4  # completed trials the study must reach
HEARTBEAT_INTERVAL = 1  # s
GRACE_PERIOD = 4  # s; a live worker's heartbeat is at most ~1 s old, so 3 s of slack
TIMEOUT = 180.0  # s; generous bound on every wait (imports, a loaded machine)
# Debian/Ubuntu keep the server binaries out of PATH, one folder per major version.
PG_DIRS = (*sorted(Path("/usr/lib/postgresql").glob("*/bin"), reverse=True), Path("/usr/local/bin"))


# ---- the two workers (this file run as a script) -----------------------------------------------
def _open(url: str):
    from ttdrake.learning.tuning import load_study, open_storage

    storage = open_storage(url, heartbeat_interval=HEARTBEAT_INTERVAL, grace_period=GRACE_PERIOD)
    return load_study(METHOD, storage, STUDY)


def _doomed_worker(url: str, marker: Path) -> None:
    """Draw a trial's parameters, say so in ``marker`` (trial number, parameters), then hang."""
    import optuna

    from ttdrake.learning.tuning import suggest

    def hang_in_the_trial(trial: optuna.Trial) -> float:
        suggest(trial, METHOD)
        trial.set_user_attr("pid", os.getpid())
        tmp = marker.with_suffix(".tmp")
        tmp.write_text(json.dumps({"number": trial.number, "params": trial.params}))
        tmp.rename(marker)  # atomic: the test never reads half a file
        while True:
            time.sleep(1.0)

    _open(url).optimize(hang_in_the_trial, n_trials=1)


def _surviving_worker(url: str) -> None:
    """Run the real objective until the study holds N_COMPLETE completed trials and no trial is
    RUNNING or WAITING (another worker's, or a retry), as ``benchmarks/tune.py
    --until-complete`` would with a worker that also waits for stragglers."""
    import optuna

    from ttdrake.learning.tuning import make_objective

    study = _open(url)
    study.sampler = optuna.samplers.TPESampler(seed=1000, n_startup_trials=8)
    real_objective = make_objective(METHOD, seeds=(0,), episodes=8, last=4)

    def objective(trial: optuna.Trial) -> float:
        trial.set_user_attr("pid", os.getpid())  # a retry inherits the dead trial's user attrs
        return real_objective(trial)

    pending = (optuna.trial.TrialState.RUNNING, optuna.trial.TrialState.WAITING)
    while True:
        trials = study.get_trials(deepcopy=False)
        done = sum(t.state == optuna.trial.TrialState.COMPLETE for t in trials)
        if done >= N_COMPLETE and not any(t.state in pending for t in trials):
            return
        study.optimize(objective, n_trials=1)


# ---- the server --------------------------------------------------------------------------------
def _missing(reason: str) -> None:
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(f"{reason} under CI=true (.ci/run installs postgresql)")
    pytest.skip(reason)


def _pg_bin(name: str) -> str:
    for folder in PG_DIRS:
        path = folder / name
        if path.is_file():
            return str(path)
    found = shutil.which(name)
    if found is None:
        _missing(f"PostgreSQL's {name} not found (apt-get install postgresql)")
    return found


@pytest.fixture
def postgres_url() -> Iterator[str]:
    """A fresh PostgreSQL server with an empty database; the SQLAlchemy URL of the database."""
    try:
        import psycopg2
    except ImportError:
        _missing("psycopg2 not installed (pip install -e '.[baselines]')")
    initdb, pg_ctl = _pg_bin("initdb"), _pg_bin("pg_ctl")
    as_user: list[str] = []
    if os.geteuid() == 0:
        runuser = shutil.which("runuser")
        if runuser is None:
            _missing("running as root without runuser: postgres refuses to run as root")
        as_user = [runuser, "-u", "nobody", "--"]
    # The folder is mkdtemp's (not pytest's tmp_path, whose parents are closed to other users).
    root = Path(tempfile.mkdtemp(prefix="ttdrake-pg-"))
    if as_user:
        shutil.chown(root, "nobody", "nogroup")
    data = root / "data"
    log = root / "server.log"

    def run(cmd: list[str]) -> None:
        done = subprocess.run(
            as_user + cmd, capture_output=True, text=True, timeout=TIMEOUT, check=False
        )
        assert done.returncode == 0, f"{cmd[0]} failed:\n{done.stdout}\n{done.stderr}"

    options = f"-k {root} -c listen_addresses='' -p 5432"
    try:
        run([initdb, "-D", str(data), "-U", "ttdrake", "--auth=trust", "--no-locale",
             "-E", "UTF8"])  # fmt: skip
        run([pg_ctl, "start", "-w", "-t", str(int(TIMEOUT)), "-D", str(data), "-l", str(log),
             "-o", options])  # fmt: skip
        conn = psycopg2.connect(host=str(root), port=5432, user="ttdrake", dbname="postgres")
        conn.autocommit = True
        with conn.cursor() as cur:
            cur.execute("CREATE DATABASE optuna")
        conn.close()
        yield f"postgresql+psycopg2://ttdrake@/optuna?host={root}&port=5432"
    finally:
        subprocess.run(as_user + [pg_ctl, "stop", "-D", str(data), "-m", "immediate"],
                       capture_output=True, timeout=TIMEOUT, check=False)  # fmt: skip
        shutil.rmtree(root, ignore_errors=True)


# ---- the test ----------------------------------------------------------------------------------
def _wait(condition: Callable[[], bool], what: str, procs: dict[str, subprocess.Popen]) -> None:
    deadline = time.monotonic() + TIMEOUT
    while not condition():
        for name, proc in procs.items():
            assert proc.poll() is None, f"{name} worker exited ({proc.returncode}) before {what}"
        assert time.monotonic() < deadline, f"timed out after {TIMEOUT:.0f} s waiting for {what}"
        time.sleep(0.1)


def _start(role: str, url: str, folder: Path, *extra: str) -> subprocess.Popen:
    with open(folder / f"{role}.log", "w") as log:  # the child keeps its own copy
        return subprocess.Popen(
            [sys.executable, __file__, role, url, *extra],
            stdout=log,
            stderr=subprocess.STDOUT,
            cwd=Path(__file__).resolve().parents[2],
        )


@pytest.mark.filterwarnings("ignore::optuna.exceptions.ExperimentalWarning")  # heartbeat, retry
def test_killed_worker_trial_fails_and_is_retried(postgres_url: str, tmp_path: Path) -> None:
    import optuna

    from ttdrake.learning.tuning import make_objective

    Retry = optuna.storages.RetryHeartbeatStaleTrialCallback
    State = optuna.trial.TrialState
    study = _open(postgres_url)  # created (defaults enqueued) before any worker starts
    marker = tmp_path / "doomed-trial.json"
    procs: dict[str, subprocess.Popen] = {}
    try:
        procs["doomed"] = _start("doomed", postgres_url, tmp_path, str(marker))
        _wait(marker.is_file, "the doomed worker's trial to start", procs)
        doomed = json.loads(marker.read_text())
        procs["surviving"] = _start("surviving", postgres_url, tmp_path)
        doomed_pid, survivor_pid = procs["doomed"].pid, procs["surviving"].pid

        def trial(number: int) -> optuna.trial.FrozenTrial:
            return study.get_trials(deepcopy=False)[number]

        started = trial(doomed["number"]).datetime_start
        assert started is not None
        late = started + datetime.timedelta(seconds=GRACE_PERIOD + 2 * HEARTBEAT_INTERVAL)

        def survivor_checked_staleness_late() -> bool:
            # Each trial a worker starts first fails the study's stale trials.
            return any(
                t.state == State.COMPLETE and t.datetime_start > late
                for t in study.get_trials(deepcopy=False)
            )

        _wait(survivor_checked_staleness_late, "a survivor trial past the grace period", procs)
        # Alive and heartbeating, the doomed worker's long trial is not failed.
        assert trial(doomed["number"]).state == State.RUNNING

        killed_at = datetime.datetime.now()
        procs["doomed"].send_signal(signal.SIGKILL)
        assert procs["doomed"].wait(timeout=TIMEOUT) == -signal.SIGKILL
        del procs["doomed"]
        assert procs["surviving"].wait(timeout=TIMEOUT) == 0
        del procs["surviving"]
    finally:
        for proc in procs.values():
            proc.kill()
            proc.wait(timeout=TIMEOUT)
        logs = "\n".join(f"--- {p.name}\n{p.read_text()[-3000:]}" for p in tmp_path.glob("*.log"))
        print(logs)  # shown by pytest when the test fails

    trials = study.get_trials(deepcopy=True)
    dead = trials[doomed["number"]]
    assert dead.state == State.FAIL
    assert dead.params == doomed["params"]
    assert dead.user_attrs["pid"] == doomed_pid
    # Failed only after a whole grace period without a heartbeat (the last one came at most one
    # interval before the kill).
    assert dead.datetime_complete is not None
    assert dead.datetime_complete >= killed_at + datetime.timedelta(
        seconds=GRACE_PERIOD - HEARTBEAT_INTERVAL
    )

    retries = [t for t in trials if Retry.retried_trial_number(t) == dead.number]
    assert len(retries) == 1
    retry = retries[0]
    assert retry.number > dead.number
    assert Retry.retry_history(retry) == [dead.number]
    assert retry.state == State.COMPLETE
    assert retry.params == dead.params
    assert retry.user_attrs["pid"] == survivor_pid  # run by the surviving worker
    # The retry's value is the real objective of the dead trial's parameters (deterministic).
    again = optuna.create_study(direction="minimize")
    again.enqueue_trial(dead.params)
    again.optimize(make_objective(METHOD, seeds=(0,), episodes=8, last=4), n_trials=1)
    assert retry.value == pytest.approx(again.trials[0].value, abs=1e-12)

    assert sum(t.state == State.COMPLETE for t in trials) >= N_COMPLETE
    assert sum(t.state == State.FAIL for t in trials) == 1
    assert not [t.number for t in trials if t.state in (State.RUNNING, State.WAITING)]


if __name__ == "__main__":
    role, url = sys.argv[1], sys.argv[2]
    if role == "doomed":
        _doomed_worker(url, Path(sys.argv[3]))
    else:
        _surviving_worker(url)
