"""Fault-suite helper: SIGKILL a service process at seeded random moments, many times, cheaply.

Imports the service once, then for each kill forks a child that plays the server: a RunManager (SQLite
registry, real engine, real MCAP recorder) running one live and one batch run; the host SIGKILLs it after a
seeded random delay and records the wall time of the kill. Forking from this single-threaded host skips the
seconds of imports a fresh `rsv serve` costs on a loaded machine, so 20 kills fit in well under a minute;
tests/reliability/test_orphans.py kills a real `rsv serve` (with its process pool) instead.

Usage: python kill_host.py OUT_DIR --kills N --seed S   (prints one JSON line per kill)
"""

from __future__ import annotations

import argparse
import json
import os
import random
import select
import signal
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

import server.runs.executor as executor  # noqa: E402
from rsv_engine.mission.presets import get_preset  # noqa: E402
from server.core.config import Settings  # noqa: E402
from server.runs.manager import RunManager  # noqa: E402

LIVE_SPEED = 10.0  # x real time
DURATION_S = 3600.0  # longer than any kill delay: every run is active when the kill comes
DELAY_S = (0.05, 2.5)  # the random moment, wall time after both runs started
EARLY_EVERY = 5  # every 5th kill comes instead at a random moment of the start-up (registry writes, log opening)
EARLY_DELAY_S = (0.0, 1.0)  # wall time after the fork (the start-up takes ~0.2-1 s here)
READY_TIMEOUT_S = 60.0
SAMPLE_S = 0.02  # how often the child reports the simulated time each run has reached (wall time)


def child(data_dir: Path, ready_fd: int) -> None:
    """Play the server: start a live and a batch run, then report their progress every SAMPLE_S until killed."""
    # The batch worker reports its progress this often (default 0.25 s): the samples below see it promptly.
    executor.CHECK_PERIOD_S = SAMPLE_S
    settings = Settings(data_dir=data_dir, viser_enabled=False, batch_executor="thread", batch_workers=1)
    manager = RunManager(settings)
    manager.start()
    scenario = get_preset("paper").model_copy(update={"duration_s": DURATION_S})
    t0 = time.time()
    live = manager.create(scenario, mode="live", speed=LIVE_SPEED).id
    batch = manager.create(scenario, mode="batch").id
    os.write(ready_fd, (json.dumps({"live": live, "batch": batch, "t_start": t0}) + "\n").encode())
    while True:
        sample = [time.time(), manager.get(live).sim_time_s, manager.get(batch).sim_time_s]
        os.write(ready_fd, (json.dumps(sample) + "\n").encode())
        time.sleep(SAMPLE_S)


def _read_all(fd: int) -> str:
    chunks = []
    while chunk := os.read(fd, 65536):
        chunks.append(chunk)
    return b"".join(chunks).decode()


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("out", type=Path)
    ap.add_argument("--kills", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = random.Random(args.seed)
    for k in range(args.kills):
        data_dir = args.out / f"kill-{k:02d}"
        r, w = os.pipe()
        t_fork = time.time()
        pid = os.fork()
        if pid == 0:  # the child: never returns into the host's loop
            os.close(r)
            try:
                child(data_dir, w)
            finally:
                os._exit(0)
        os.close(w)
        early = k % EARLY_EVERY == EARLY_EVERY - 1
        if early:
            delay = rng.uniform(*EARLY_DELAY_S)
        else:
            ready, _, _ = select.select([r], [], [], READY_TIMEOUT_S)
            if not ready:
                os.kill(pid, signal.SIGKILL)
                raise SystemExit(f"kill {k}: the child did not start within {READY_TIMEOUT_S} s")
            delay = rng.uniform(*DELAY_S)
        time.sleep(delay)  # the pipe holds the samples meanwhile (64 KiB: ~600 of them)
        t_kill = time.time()
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        lines = _read_all(r).splitlines()
        os.close(r)
        info = json.loads(lines[0]) if lines and lines[0].endswith("}") else {}  # an early kill may precede it
        samples = [json.loads(x) for x in lines[1:] if x.endswith("]")]
        out = {"data_dir": str(data_dir), "delay_s": delay, "early": early, "t_fork": t_fork, "t_kill": t_kill}
        print(json.dumps({**info, **out, "pid": pid, "samples": samples}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
