"""Evaluations that survive interruption (issue 15): real processes killed with
SIGKILL or interrupted with SIGINT at chunk boundaries and resumed, a worker killed
mid-run, and results files written atomically (a writer killed at random moments)."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from uav_subsume_env.cli import main

ARGS = [
    "evaluate",
    "--scenario",
    "trap",
    "--episodes",
    "6",
    "--seed",
    "3",
    "--time-limit",
    "3",
    "--quiet",
    "--chunk-size",
    "1",
]
FILES = ("summary.json", "uavs.csv", "episodes.csv")


def _cli(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "uav_subsume_env.cli", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _files(out: Path) -> dict[str, bytes]:
    return {n: (out / n).read_bytes() for n in FILES}


def _wait_chunks(proc: subprocess.Popen, out: Path, n: int, timeout: float = 600):
    t0 = time.monotonic()
    while len(list((out / ".partial").glob("chunk_*.pkl"))) < n:
        assert proc.poll() is None, proc.communicate()[1][-2000:]
        assert time.monotonic() - t0 < timeout, "no chunk finished in time"
        time.sleep(0.05)


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """The uninterrupted run (in this process, one worker)."""
    out = tmp_path_factory.mktemp("resume") / "reference"
    assert main([*ARGS, "--workers", "1", "--out", str(out)]) == 0
    assert not (out / ".partial").exists()
    return out


def test_killed_evaluation_resumes_to_the_same_files(reference, tmp_path, capsys):
    """SIGKILL after 1 and after 3 of 6 chunks: --resume flies only the rest, and
    summary.json and the CSV files equal the uninterrupted run's byte for byte."""
    for kill_after in (1, 3):
        out = tmp_path / f"killed{kill_after}"
        proc = _cli([*ARGS, "--workers", "1", "--out", str(out)])
        _wait_chunks(proc, out, kill_after)
        proc.kill()
        proc.wait()
        assert not (out / "summary.json").exists()
        if kill_after == 1:  # other arguments in that folder: a one-line error
            assert main([*ARGS, "--seed", "4", "--resume", "--out", str(out)]) == 2
            err = capsys.readouterr().err.strip()
            assert "other arguments" in err and "seed: 3 there, 4 now" in err
            assert len(err.splitlines()) == 1
        assert main([*ARGS, "--workers", "1", "--resume", "--out", str(out)]) == 0
        assert _files(out) == _files(reference)
        run = json.loads((out / "run.json").read_text())
        assert run["resumed"]["seeds_done_before"] >= kill_after
        assert not (out / ".partial").exists()


def test_ctrl_c_saves_and_says_how_to_resume(reference, tmp_path):
    out = tmp_path / "interrupted"
    proc = _cli([*ARGS, "--workers", "1", "--out", str(out)])
    _wait_chunks(proc, out, 2)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err[-2000:]
    assert "--resume" in err and "finished chunks are saved" in err
    assert main([*ARGS, "--workers", "1", "--resume", "--out", str(out)]) == 0
    assert _files(out) == _files(reference)


def test_resume_without_an_unfinished_run_is_an_error(tmp_path, capsys):
    assert main([*ARGS, "--resume", "--out", str(tmp_path / "empty")]) == 2
    assert "holds no unfinished evaluation" in capsys.readouterr().err


def _children(pid: int) -> list[int]:
    kids = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    return [int(k) for k in kids]


def _start_time(pid: int) -> int:
    return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[19])


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
def test_worker_killed_mid_run_is_retried(reference, tmp_path):
    """A pool worker killed with SIGKILL during the sweep: its seeds are flown again,
    and no seed is missing from the result."""
    out = tmp_path / "worker_killed"
    proc = _cli([*ARGS, "--workers", "2", "--out", str(out)])
    _wait_chunks(proc, out, 1)
    # the manager process starts first, the two pool workers after it
    kids = sorted(_children(proc.pid), key=_start_time)
    assert len(kids) >= 3, kids
    os.kill(kids[-1], signal.SIGKILL)
    _, err = proc.communicate(timeout=900)
    assert proc.returncode == 0, err[-2000:]
    assert "a worker process died" in err
    assert _files(out) == _files(reference)
    doc = json.loads((out / "summary.json").read_text())
    assert [e["seed"] for e in doc["episodes"]] == list(range(3, 9))


_WRITER = """
import json, sys
from uav_subsume_env._atomic import atomic_write_text
path, n = sys.argv[1], 0
print("ready", flush=True)
while True:
    n += 1
    atomic_write_text(path, json.dumps({"n": n, "payload": "x" * 2_000_000}))
"""


def test_results_files_are_never_half_written(tmp_path):
    """A writer killed at 25 random moments: the file is always the old or the new
    version, complete; a kill between the write and the rename leaves the target
    whole (and at most a hidden temporary file)."""
    target = tmp_path / "summary.json"
    rng = random.Random(0)
    seen = set()
    for _ in range(25):
        proc = subprocess.Popen(
            [sys.executable, "-c", _WRITER, str(target)],
            stdout=subprocess.PIPE,
            text=True,
        )
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(rng.random() * 0.3)
        proc.kill()
        proc.wait()
        if not target.exists():  # killed before its first rename
            continue
        doc = json.loads(target.read_text())
        assert len(doc["payload"]) == 2_000_000
        seen.add(doc["n"])
    assert seen, "the writer never finished a file"
    assert all(
        p.name.startswith(".summary.") for p in tmp_path.iterdir() if p != target
    )


def test_atomic_folder_replaces_whole_or_not_at_all(tmp_path):
    """``atomic_folder``: the new folder replaces the old one only when the block
    ends; a block that raises leaves the old folder as it was and no temporary
    folder; the temporary names are the ones ``--resume`` cleans up."""
    from train.checkpoint import _LEFTOVER
    from uav_subsume_env._atomic import atomic_folder

    target = tmp_path / "step_000000120"
    with atomic_folder(target) as tmp:
        assert _LEFTOVER.match(tmp.name), tmp.name
        tmp.mkdir()
        (tmp / "a.txt").write_text("one")
    assert (target / "a.txt").read_text() == "one"
    with atomic_folder(target) as tmp:
        tmp.mkdir()
        (tmp / "b.txt").write_text("two")
    assert sorted(p.name for p in target.iterdir()) == ["b.txt"]
    with pytest.raises(KeyboardInterrupt):
        with atomic_folder(target) as tmp:
            tmp.mkdir()
            (tmp / "c.txt").write_text("three")
            raise KeyboardInterrupt
    assert sorted(p.name for p in target.iterdir()) == ["b.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["step_000000120"]
    with pytest.raises(RuntimeError, match="nothing was written"):
        with atomic_folder(target):
            pass
