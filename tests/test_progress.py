"""progress.jsonl (radar_mjx/progress.py): rows, sessions, torn lines, memory read-outs."""

import dataclasses
import os
import time

from radar_mjx.progress import PROGRESS, ProgressLog, read_progress, rss_mb
from radar_mjx.records import RunCounters


@dataclasses.dataclass
class _Group:   # the two GroupState fields a row reads
    fwd_ok: list
    rev_ok: list


COUNTS = RunCounters(stored=3, D=1, E=1, discarded_forward=2, gated=0)
STATE = [_Group([True, False, True], [True]), _Group([True], [False])]


def test_rows_are_spaced_and_count_outcomes(tmp_path):
    """A row at the first tick, none within every_s, one at final; attempts and successes summed over groups."""
    log = ProgressLog(str(tmp_path), time.perf_counter(), every_s=3600)
    log.tick(8, COUNTS, STATE)
    log.tick(16, COUNTS, STATE)                # within every_s: no row
    log.tick(24, COUNTS, STATE, final=True)
    rows = read_progress(str(tmp_path))
    assert [(r["control_steps"], r["final"], r["session"]) for r in rows] == [(8, False, 0), (24, True, 0)]
    r = rows[-1]
    assert (r["forward_attempts"], r["forward_successes"], r["reverse_attempts"], r["reverse_successes"]) == (4, 3, 2, 1)
    assert (r["stored"], r["D"], r["E"], r["discarded_forward"]) == (3, 1, 1, 2)
    assert r["rss_mb"] is not None and r["rss_mb"] > 10        # this test process, from /proc (Linux)
    assert 0 <= r["wall_s"] < 60


def test_a_resumed_run_appends_a_new_session_after_a_torn_line(tmp_path):
    """A torn last line (killed mid-append) is skipped and does not swallow the next session's first row."""
    ProgressLog(str(tmp_path), time.perf_counter()).tick(8, COUNTS, STATE)
    with open(os.path.join(tmp_path, PROGRESS), "a") as f:
        f.write('{"session": 0, "wall_s": 9')            # torn
    ProgressLog(str(tmp_path), time.perf_counter()).tick(8, COUNTS, STATE)
    assert [r["session"] for r in read_progress(str(tmp_path))] == [0, 1]


def test_rss_of_a_missing_process_is_none():
    """Memory read-outs return None (not an error) where /proc has nothing."""
    assert rss_mb(2**31 - 1) is None


class _Device:
    def __init__(self, stats):
        self.stats = stats

    def memory_stats(self):
        return self.stats


def test_device_memory_sums_devices_that_report_it(monkeypatch):
    """bytes_in_use summed over the devices that report it (GPU); None when none does (CPU returns None)."""
    import jax

    from radar_mjx import progress

    monkeypatch.setattr(jax, "local_devices", lambda: [_Device({"bytes_in_use": 5, "peak_bytes_in_use": 9}),
                                                       _Device({"bytes_in_use": 7})])
    assert progress.device_bytes_in_use() == 12
    monkeypatch.setattr(jax, "local_devices", lambda: [_Device(None)])
    assert progress.device_bytes_in_use() is None
