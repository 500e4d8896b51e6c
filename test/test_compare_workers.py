"""``lyapet compare``'s workers: one that dies ends the command at once with one line
naming its strategy; one whose run raises comes back as one line too."""
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from lyapet_ros.report.parallel import Job, WorkerFailed, run_parallel

from conftest import BIN


def _square(x):
    return x * x


def _die():
    os.kill(os.getpid(), signal.SIGKILL)


def _raise():
    raise ValueError("no\nsuch value")


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        try:
            if d.name.isdigit() and int(
                    (d / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(d.name))
        except (OSError, IndexError, ValueError):
            continue                                  # gone meanwhile
    return out


def _alive(pid: int) -> bool:
    try:
        return "zombie" not in Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False


def test_the_results_come_back_in_order_from_fewer_workers():
    jobs = [Job(f"x{i}", _square, (i,)) for i in range(7)]
    assert run_parallel(jobs, 2) == [i * i for i in range(7)]


def test_a_worker_that_dies_is_named_and_the_others_end():
    jobs = [Job("fine", _square, (3,)), Job("strategy 'petc'", _die),
            Job("never", time.sleep, (600,))]
    with pytest.raises(WorkerFailed) as e:
        run_parallel(jobs, 3)
    assert e.value.kind == "died" and not e.value.user
    assert str(e.value) == "strategy 'petc': the worker was killed by SIGKILL"
    assert _children(os.getpid()) == []                # the sleeper was ended too


def test_a_job_that_raises_comes_back_as_one_line():
    with pytest.raises(WorkerFailed) as e:
        run_parallel([Job("strategy 'event'", _raise)], 1)
    assert str(e.value) == "strategy 'event': ValueError: no such value" and e.value.user


@pytest.mark.slow
def test_sigkill_of_a_compare_worker_ends_the_command_with_one_line():
    p = subprocess.Popen([str(BIN / "lyapet"), "compare", "acc_distance"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not _children(p.pid):                   # the workers are at it
            assert time.monotonic() < deadline and p.poll() is None
            time.sleep(0.05)
        os.kill(_children(p.pid)[0], signal.SIGKILL)
        _, err = p.communicate(timeout=60)            # (it hung for good before)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert p.returncode == 1 and len(lines) == 1, err
    assert lines[0].startswith("lyapet: error: ") and lines[0].endswith(
        ": the worker was killed by SIGKILL"), err
    assert "strategy '" in lines[0] or "tau_min(x0)" in lines[0]
    assert _children(p.pid) == []


@pytest.mark.slow
def test_the_workers_die_with_a_sigkilled_compare():
    p = subprocess.Popen([str(BIN / "lyapet"), "compare", "acc_distance"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while len(_children(p.pid)) < 2:
        assert time.monotonic() < deadline and p.poll() is None
        time.sleep(0.05)
    workers = _children(p.pid)
    p.kill()
    p.wait()
    deadline = time.monotonic() + 30
    while any(_alive(w) for w in workers):
        assert time.monotonic() < deadline, "a compare worker lives on its parent"
        time.sleep(0.05)
