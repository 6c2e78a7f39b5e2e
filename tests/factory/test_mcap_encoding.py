"""`generate --mcap-encoding protobuf|json`: the run's files are in the chosen encoding, recorded in
config.json and each file's format record, with the same episodes either way; replay, the writer's
encoder processes, `inspect` and resume read and keep the run's encoding."""

import json
import os

import pytest
from factory_common import ARGS, manifest

from radar_mjx import cli
from radar_mjx.commands.replay import replay_episode
from radar_mjx.config import FactoryConfig, resume_config
from radar_mjx.datasets.episode import DEFAULT_ENCODING, inspect_episode, read_episode
from radar_mjx.datasets.run_folder import RunWriter
from radar_mjx.errors import UsageError


@pytest.fixture(scope="module")
def run_json(tmp_path_factory):
    """The reference run's ARGS again, with --mcap-encoding json."""
    out = str(tmp_path_factory.mktemp("runs") / "json")
    assert cli.main(["generate", *ARGS, "--mcap-encoding", "json", "--out", out]) == 0
    return out


def _config(run):
    with open(os.path.join(run, "config.json")) as f:
        return json.load(f)


def test_default_run_writes_protobuf_and_records_it(run_a, capsys):
    """the default is protobuf: config.json, every file's format record and `inspect` say so."""
    assert DEFAULT_ENCODING == "protobuf" == FactoryConfig().mcap_encoding
    assert _config(run_a)["mcap_encoding"] == "protobuf"
    rows = manifest(run_a)
    for r in rows:
        info = inspect_episode(os.path.join(run_a, r["file"]))
        assert info["encoding"] == "protobuf" and "/ee_matrix" in r["message_counts"]
    assert cli.main(["inspect", run_a]) == 0
    assert json.loads(capsys.readouterr().out.splitlines()[-1])["mcap_encoding"] == "protobuf"


@pytest.mark.slow
def test_json_flag_writes_the_same_episodes_in_json(run_a, run_json):
    """--mcap-encoding json stores the very episodes of the default run (arrays and meta equal, bit
    for bit), as JSON files; manifest rows differ only in the file fields."""
    assert _config(run_json)["mcap_encoding"] == "json"
    a, j = manifest(run_a), manifest(run_json)
    assert len(a) == len(j) >= 2
    file_fields = ("message_counts", "bytes", "sha256")
    for ra, rj in zip(a, j):
        assert {k: v for k, v in ra.items() if k not in file_fields} == \
            {k: v for k, v in rj.items() if k not in file_fields}
        assert inspect_episode(os.path.join(run_json, rj["file"]))["encoding"] == "json"
        ea, ej = (read_episode(os.path.join(run, r["file"])) for run, r in ((run_a, ra), (run_json, rj)))
        assert ea.meta == ej.meta
        for k, v in ea.arrays().items():
            assert v.tobytes() == ej.arrays()[k].tobytes(), k
        assert rj["bytes"] > ra["bytes"]      # the binary encoding is the smaller one


@pytest.mark.slow
def test_json_episode_replays_exactly(run_json):
    """replay reads a JSON episode and re-simulates it with zero deviation (protobuf: test_replay.py)."""
    r = replay_episode(os.path.join(run_json, manifest(run_json)[0]["file"]))
    assert r["max_pos_dev_m"] == 0.0 and r["max_state_dev"] == 0.0 and r["ok"] is True


def test_resume_keeps_the_runs_encoding(run_json, tmp_path):
    """a resumed run encodes as its config.json says; a run made before the flag (no key) is JSON;
    a different --mcap-encoding than the run's is refused."""
    assert resume_config(FactoryConfig(resume=run_json)).mcap_encoding == "json"
    old = tmp_path / "old"
    old.mkdir()
    saved = {k: v for k, v in _config(run_json).items() if k != "mcap_encoding"}
    (old / "config.json").write_text(json.dumps(saved))
    assert resume_config(FactoryConfig(resume=str(old))).mcap_encoding == "json"
    saved["mcap_encoding"] = "protobuf"
    (old / "config.json").write_text(json.dumps(saved))
    with pytest.raises(UsageError, match="--mcap-encoding 'json' differs from the run's 'protobuf'"):
        resume_config(FactoryConfig(resume=str(old), mcap_encoding="json"))


def test_encoder_process_writes_the_writers_encoding(run_a, tmp_path):
    """RunWriter(encoding=json) gives the same JSON bytes in an encoder process as in its thread."""
    src = manifest(run_a)[0]
    ep = read_episode(os.path.join(run_a, src["file"]))
    row = {k: v for k, v in src.items() if k not in ("episode_index", "file", "num_steps", "message_counts",
                                                     "bytes", "sha256")}
    shas = []
    for procs in (0, 1):
        out = str(tmp_path / f"p{procs}")
        w = RunWriter.open(out, processes=procs, encoding="json")
        w.add(lambda idx: (ep, row))
        rows = w.finalize()
        assert inspect_episode(os.path.join(out, rows[0]["file"]))["encoding"] == "json"
        shas.append(rows[0]["sha256"])
    assert shas[0] == shas[1]
    with pytest.raises(ValueError, match="unknown MCAP encoding 'xml'"):
        RunWriter.open(str(tmp_path / "bad"), encoding="xml")
