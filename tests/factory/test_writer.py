"""The background episode writer: encoder processes give the very files and manifest that
in-thread encoding gives (the factory picks processes on machines with many CPUs)."""

import hashlib
import os

import pytest
from factory_common import manifest

from radar_mjx.datasets.episode import read_episode
from radar_mjx.datasets.run_folder import RunWriter
from radar_mjx.config import FactoryConfig
from radar_mjx.errors import UsageError


FILE_FIELDS = ("episode_index", "file", "num_steps", "message_counts", "bytes", "sha256")


def _write_all(run_four, out, processes):
    src = manifest(run_four)[:4]
    w = RunWriter.open(str(out), processes=processes)
    for i, r in enumerate(src):
        ep = read_episode(os.path.join(run_four, r["file"]))
        row = {k: v for k, v in r.items() if k not in FILE_FIELDS} | {"source_row": i}
        w.add(lambda idx, ep=ep, row=row: (ep, row))
    w.finalize()
    rows = manifest(str(out))
    digests = [hashlib.sha256(open(os.path.join(out, r["file"]), "rb").read()).hexdigest() for r in rows]
    return rows, digests


def test_encoder_processes_write_identical_files_in_index_order(run_four, tmp_path):
    rows0, dig0 = _write_all(run_four, tmp_path / "threads", 0)
    rows2, dig2 = _write_all(run_four, tmp_path / "procs", 2)
    assert len(rows0) == 4
    assert [r["episode_index"] for r in rows2] == [0, 1, 2, 3]
    assert [r["source_row"] for r in rows2] == [0, 1, 2, 3]
    assert rows0 == rows2
    assert dig0 == dig2 == [r["sha256"] for r in rows2]


def test_writer_processes_flag_is_checked():
    with pytest.raises(UsageError, match="--writer-processes"):
        FactoryConfig(writer_processes=-2).validate()
    assert FactoryConfig(writer_processes=3).writer_process_count == 3


def test_add_blocks_only_while_the_queued_bytes_exceed_the_budget(run_four, tmp_path):
    """Two episodes of 10 bytes fit a 20-byte budget; the third add waits until one is committed,
    then every episode is written in index order."""
    import threading

    src = manifest(run_four)[:3]
    eps = [read_episode(os.path.join(run_four, r["file"])) for r in src]
    rows = [{k: v for k, v in r.items() if k not in FILE_FIELDS} | {"source_row": i} for i, r in enumerate(src)]
    gate = threading.Event()

    def build(idx, ep, row):
        gate.wait(timeout=60)
        return ep, row

    w = RunWriter.open(str(tmp_path / "budget"), in_flight_bytes=20)
    for i in range(2):
        w.add(lambda idx, i=i: build(idx, eps[i], rows[i]), nbytes=10)
    third = threading.Thread(target=lambda: w.add(lambda idx: build(idx, eps[2], rows[2]), nbytes=10))
    third.start()
    third.join(timeout=0.5)
    assert third.is_alive(), "the third add returned while the budget was full"
    gate.set()
    third.join(timeout=60)
    assert not third.is_alive()
    w.finalize()
    assert [r["source_row"] for r in manifest(str(tmp_path / "budget"))] == [0, 1, 2]
    assert w.wait_s > 0 and w.in_flight.used == 0
