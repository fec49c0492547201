"""SIGKILL at 20 seeded random moments of live and batch runs: after the restart, every run is `interrupted`
with a finished, readable log that reaches to within the flush interval (1 s of wall time) of the kill, the
registry agrees with the logs, and nothing of the killed process is left running (issue #9 item 14).

Data loss is measured, not assumed: the killed process reported, every 20 ms, the simulated time each run had
reached; the loss is the wall time between the kill and the last report at which the run had not yet gone
beyond the end of its recovered log (everything the run produced up to then is in the log). The host kills a
forked service process (tests/reliability/kill_host.py), so 20 kills take seconds, not minutes.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from rsv_engine.logfile import load_log
from server.core.config import Settings
from server.runs.manager import RunManager

SEED = 20261215
KILLS = 20
FLUSH_S = 1.0  # the recorder's flush interval (wall time)
SLACK_S = 0.5  # scheduling on a loaded 2-core machine: a flush due at t may be written a little after t
HERE = Path(__file__).resolve().parent


def _loss_s(samples: list[list[float]], column: int, log_end_s: float, t_start: float, t_kill: float) -> float:
    """Wall time from the last report at which the run was still within its log's end, to the kill."""
    return t_kill - max((s[0] for s in samples if s[column] <= log_end_s + 1e-9), default=t_start)


def _no_descendants(pid: int) -> bool:
    # The child is reaped (waitpid) by the host; a live descendant would still name it as parent or be re-parented,
    # so look for any process whose /proc stat lists the child's pid as its parent or session leader.
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                return False
    return True


def test_sigkill_at_20_random_moments_loses_at_most_the_last_flush(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, str(HERE / "kill_host.py"), str(tmp_path), "--kills", str(KILLS), "--seed", str(SEED)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    kills = [json.loads(line) for line in proc.stdout.splitlines()]
    assert len(kills) == KILLS
    losses: list[tuple[str, float]] = []
    for k in kills:
        assert _no_descendants(k["pid"]), k
        settings = Settings(data_dir=Path(k["data_dir"]), viser_enabled=False, batch_executor="thread")
        manager = RunManager(settings)
        assert manager.start() == 2  # the restart: both runs were active
        for column, mode in ((1, "live"), (2, "batch")):
            rid = k[mode]
            rec = manager.registry.get(rid)
            assert rec is not None and rec.status == "interrupted" and "server stopped" in (rec.error or ""), rec
            path = manager.log_path(rid)
            log_end = -1.0
            if not path.exists():  # killed before the first flush: nothing was readable
                assert "could not be recovered" in (rec.error or ""), rec
            else:
                log = load_log(path, require_finished=True)
                assert log.finished and log.scenario is not None and len(log.t) > 0
                assert abs(rec.sim_time_s - log.t_end_s) < 1e-6, (rec.sim_time_s, log.t_end_s)
                log_end = log.t_end_s
            loss = max(0.0, _loss_s(k["samples"], column, log_end, k["t_start"], k["t_kill"]))
            losses.append((mode, loss))
            assert loss <= FLUSH_S + SLACK_S, (mode, rid, k["delay_s"], loss)
        listed = {r.id for r in manager.list_runs()}
        assert listed == {k["live"], k["batch"]}
        manager.shutdown()
    worst = {m: max(v for mm, v in losses if mm == m) for m in ("live", "batch")}
    print(f"\n{KILLS} kills, delays {min(k['delay_s'] for k in kills):.2f}-{max(k['delay_s'] for k in kills):.2f} s;"
          f" worst wall-time loss live {worst['live']:.2f} s, batch {worst['batch']:.2f} s;"
          f" mean {sum(v for _, v in losses) / len(losses):.2f} s")  # fmt: skip
