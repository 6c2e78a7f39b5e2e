"""The LeRobot v3.0 dataset writer: open / add_episode / finalize, written atomically.

Everything goes into `<out>.tmp-<pid>`; `finalize()` writes the metadata last and renames the
folder to `out`, so a folder under the final name is always complete (a killed export leaves
only a temporary folder, which the next export removes). Parquet via pyarrow alone.
"""

from __future__ import annotations

import json
import os
import shutil
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from . import stats as st
from .schema import CODEBASE_VERSION, POINTS, POINTS_ID, POINTS_MASK, Schema
from .video import VIDEO_PATH, VideoOptions, VideoStream

DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
TASKS_PATH = "meta/tasks.parquet"
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
PROVENANCE_PATH = "meta/radar_export.json"     # ours: what was exported, with which options (also "complete")
TMP_INFIX = ".tmp-"
OLD_INFIX = ".old-"          # an export being replaced, for the instant between two renames

_ARROW = {"float32": pa.float32(), "int64": pa.int64(), "int32": pa.int32(), "bool": pa.bool_()}
_NO_STATS = (POINTS_MASK, POINTS_ID)             # a mask and categorical ids: no mean/std


def read_provenance(out: str) -> dict | None:
    """The provenance record of a complete export at `out`, or None (absent, or not a radar-mjx export)."""
    try:
        with open(os.path.join(out, PROVENANCE_PATH)) as f:
            return json.load(f)
    except (OSError, ValueError):
        return None


def remove_stale_temporaries(out: str) -> list[str]:
    """Delete `<out>.tmp-<pid>` / `<out>.old-<pid>` folders whose process is gone (a killed export)."""
    parent, base = os.path.split(os.path.abspath(out))
    gone = []
    for name in os.listdir(parent) if os.path.isdir(parent) else []:
        infix = next((i for i in (TMP_INFIX, OLD_INFIX) if name.startswith(base + i)), None)
        if infix is None:
            continue
        pid = name[len(base + infix):]
        if pid.isdigit() and int(pid) != os.getpid() and _alive(int(pid)):
            continue
        shutil.rmtree(os.path.join(parent, name), ignore_errors=True)
        gone.append(os.path.join(parent, name))
    return gone


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _arrow_type(ft: dict) -> pa.DataType:
    t = _ARROW[ft["dtype"]]
    shape = ft["shape"]
    if shape == [1]:
        return t
    for n in reversed(shape):           # [P, 3] -> fixed_size_list<fixed_size_list<t, 3>, P>
        t = pa.list_(t, n)
    return t


def _column(values: np.ndarray, typ: pa.DataType) -> pa.Array:
    """Flat numpy [T, *shape] -> an arrow column of fixed-size lists (or scalars)."""
    if not pa.types.is_fixed_size_list(typ):
        return pa.array(values, type=typ)
    arr = pa.array(values.reshape(-1), type=_leaf(typ))
    sizes = []
    t = typ
    while pa.types.is_fixed_size_list(t):
        sizes.append(t.list_size)
        t = t.value_type
    for n in reversed(sizes):
        arr = pa.FixedSizeListArray.from_arrays(arr, n)
    return arr


def _leaf(t: pa.DataType) -> pa.DataType:
    while pa.types.is_fixed_size_list(t):
        t = t.value_type
    return t


def tasks_table(tasks: list[str]) -> pa.Table:
    """meta/tasks.parquet: column task_index, the task strings as the pandas index `task`
    (LeRobot reads it with pandas.read_parquet and looks tasks up by index)."""
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode", "numpy_type": "object",
                            "metadata": {"encoding": "UTF-8"}}],
        "columns": [{"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
                     "numpy_type": "int64", "metadata": None},
                    {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object",
                     "metadata": None}],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.0",      # the layout of this record (unchanged since pandas 1.0)
    }
    t = pa.table({"task_index": pa.array(np.arange(len(tasks)), pa.int64()), "task": pa.array(tasks, pa.string())})
    return t.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})


class LeRobotWriter:
    """Writes a LeRobot v3.0 dataset at `out` (see the package docstring for the layout).

    schema: the features. robot_type: info.json's robot_type. video: encoder settings of the
    camera streams. data_file_mb / video_file_mb / chunks_size: LeRobot's file rotation (a new
    data/video file once one reaches that size; 1000 files per chunk folder).
    """

    def __init__(self, out: str, schema: Schema, *, robot_type: str = "panda",
                 video: VideoOptions = VideoOptions(), data_file_mb: float = 100, video_file_mb: float = 200,
                 chunks_size: int = 1000):
        self.out = os.path.abspath(out)
        self.tmp = f"{self.out}{TMP_INFIX}{os.getpid()}"
        self.schema, self.robot_type, self.video = schema, robot_type, video
        self.data_file_mb, self.video_file_mb, self.chunks_size = data_file_mb, video_file_mb, chunks_size
        self.features = schema.features()
        self._data_keys = [k for k, ft in self.features.items() if ft["dtype"] != "video"]
        self._arrow = pa.schema([(k, _arrow_type(self.features[k])) for k in self._data_keys])
        shutil.rmtree(self.tmp, ignore_errors=True)
        os.makedirs(os.path.join(self.tmp, "meta"))
        self._tasks: dict[str, int] = {}
        self._episodes: list[dict] = []
        self._stats: dict[str, list[st.Stats]] = {}
        self._frames = 0
        self._data_file_number = 0
        self._data_file_bytes = 0
        self._data_writer: pq.ParquetWriter | None = None
        self._videos = {c.name: VideoStream(self.tmp, c.key, schema.fps, c.height, c.width, video,
                                            max_file_mb=video_file_mb, chunks_size=chunks_size)
                        for c in schema.cameras}
        self._done = False

    @property
    def frames(self) -> int:
        """Frames written so far (all episodes)."""
        return self._frames

    # ------------------------------------------------------------------------------ lifecycle
    def __enter__(self):
        return self

    def __exit__(self, exc_type, *_):
        if exc_type is not None or not self._done:
            self.discard()

    def discard(self) -> None:
        """Drop everything written (the temporary folder); `out` is left as it was."""
        self._close_files()
        shutil.rmtree(self.tmp, ignore_errors=True)
        self._done = True

    def add_episode(self, columns: dict[str, np.ndarray], tasks: list[str], images: dict[str, np.ndarray],
                    meta: dict[str, Any]) -> int:
        """Append one episode; returns its episode_index.

        columns: the per-frame arrays of every non-index, non-video feature ([T, *shape]; see
        schema.episode_columns). tasks: [T] task string per frame. images: camera name ->
        [T, H, W, 3] uint8 for every camera of the schema. meta: extra episode columns (JSON
        values; the same keys for every episode). ValueError names the field that does not fit.
        """
        if self._done:
            raise RuntimeError("add_episode after finalize/discard")
        T = len(tasks)
        if T < 1:
            raise ValueError("an episode needs at least one frame")
        ep_index = len(self._episodes)
        new_tasks = {t: len(self._tasks) + i for i, t in enumerate(t for t in dict.fromkeys(tasks) if t not in self._tasks)}
        task_ids = {**self._tasks, **new_tasks}
        cols = dict(columns)
        cols["timestamp"] = (np.arange(T) / self.schema.fps).astype(np.float32)
        cols["frame_index"] = np.arange(T, dtype=np.int64)
        cols["episode_index"] = np.full(T, ep_index, np.int64)
        cols["index"] = np.arange(self._frames, self._frames + T, dtype=np.int64)
        cols["task_index"] = np.array([task_ids[t] for t in tasks], np.int64)
        for k in self._data_keys:                      # check everything before anything is written
            ft = self.features[k]
            if k not in cols:
                raise ValueError(f"episode is missing feature {k!r}")
            v = cols[k] = np.asarray(cols[k])
            want = (T,) if ft["shape"] == [1] else (T, *ft["shape"])
            if v.shape != want or v.dtype != np.dtype(ft["dtype"]):
                raise ValueError(f"{k}: expected {list(want)} {ft['dtype']}, got {list(v.shape)} {v.dtype}")
            if v.dtype.kind == "f" and not np.all(np.isfinite(v)):
                raise ValueError(f"{k}: non-finite values")
        if set(images) != set(self._videos):
            raise ValueError(f"images for cameras {sorted(images)}, the export has {sorted(self._videos)}")
        for c in self.schema.cameras:
            frames = images[c.name] = np.asarray(images[c.name])
            if frames.shape != (T, c.height, c.width, 3) or frames.dtype != np.uint8:
                raise ValueError(f"camera {c.name!r}: expected [{T}, {c.height}, {c.width}, 3] uint8, "
                                 f"got {list(frames.shape)} {frames.dtype}")

        self._tasks.update(new_tasks)
        table = pa.Table.from_arrays([_column(cols[k], self._arrow.field(k).type) for k in self._data_keys],
                                     schema=self._arrow)
        row: dict[str, Any] = {"episode_index": ep_index, "tasks": list(dict.fromkeys(tasks)), "length": T}
        row.update(self._write_data(table, T))
        ep_stats = self._episode_stats(cols)
        for name, vs in self._videos.items():
            row.update(vs.add_episode(images[name]))
            ep_stats[vs.key] = st.image_stats(images[name])
        row["meta/episodes/chunk_index"] = 0
        row["meta/episodes/file_index"] = 0
        for f, s in ep_stats.items():
            self._stats.setdefault(f, []).append(s)
            for k, v in s.items():
                row[f"stats/{f}/{k}"] = v.tolist()
        row.update(meta)
        self._episodes.append(row)
        self._frames += T
        return ep_index

    def finalize(self, provenance: dict, *, replace: bool = False) -> dict:
        """Write meta/ (episodes, tasks, stats, info, then provenance) and rename the folder to `out`.

        replace: an existing `out` is replaced (else it must not exist). Returns a summary."""
        if self._done:
            raise RuntimeError("finalize after finalize/discard")
        if not self._episodes:
            raise ValueError("no episodes to write")
        self._close_files()
        t = self.tmp
        os.makedirs(os.path.dirname(os.path.join(t, EPISODES_PATH)))
        pq.write_table(pa.Table.from_pylist(self._episodes), os.path.join(t, EPISODES_PATH))
        pq.write_table(tasks_table(list(self._tasks)), os.path.join(t, TASKS_PATH))
        glob_stats = {f: st.aggregate(v) for f, v in self._stats.items()}
        _write_json(os.path.join(t, STATS_PATH), st.to_json(glob_stats))
        features = json.loads(json.dumps(self.features))
        for c in self.schema.cameras:
            features[c.key]["info"] = self._videos[c.name].info()
        n = len(self._episodes)
        info = {"codebase_version": CODEBASE_VERSION, "robot_type": self.robot_type, "total_episodes": n,
                "total_frames": self._frames, "total_tasks": len(self._tasks), "chunks_size": self.chunks_size,
                "data_files_size_in_mb": self.data_file_mb, "video_files_size_in_mb": self.video_file_mb,
                "fps": self.schema.fps, "splits": {"train": f"0:{n}"}, "data_path": DATA_PATH,
                "video_path": VIDEO_PATH if self.schema.cameras else None, "features": features}
        _write_json(os.path.join(t, INFO_PATH), info)
        _write_json(os.path.join(t, PROVENANCE_PATH), provenance)
        _fsync_tree(t)
        if os.path.exists(self.out):
            if not replace:
                raise FileExistsError(f"{self.out} exists")
            old = f"{self.out}{OLD_INFIX}{os.getpid()}"
            os.replace(self.out, old)
            os.replace(t, self.out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(t, self.out)
        self._done = True
        return {"out": self.out, "episodes": n, "frames": self._frames, "tasks": len(self._tasks),
                "fps": self.schema.fps, "cameras": [c.name for c in self.schema.cameras],
                "points": self.schema.num_points, "data_files": self._data_file_number}

    # ------------------------------------------------------------------------------ internals
    def _write_data(self, table: pa.Table, T: int) -> dict:
        if self._data_writer is not None and self._data_file_bytes + table.nbytes > self.data_file_mb * 1024 ** 2:
            self._data_writer.close()
            self._data_writer = None
        if self._data_writer is None:
            n = self._data_file_number
            path = os.path.join(self.tmp, DATA_PATH.format(chunk_index=n // self.chunks_size,
                                                           file_index=n % self.chunks_size))
            os.makedirs(os.path.dirname(path), exist_ok=True)
            self._data_writer = pq.ParquetWriter(path, self._arrow, compression="snappy")
            self._data_file_number += 1
            self._data_file_bytes = 0
        self._data_writer.write_table(table)
        self._data_file_bytes += table.nbytes
        n = self._data_file_number - 1
        return {"data/chunk_index": n // self.chunks_size, "data/file_index": n % self.chunks_size,
                "dataset_from_index": self._frames, "dataset_to_index": self._frames + T}

    def _episode_stats(self, cols: dict[str, np.ndarray]) -> dict[str, st.Stats]:
        out = {}
        for k in self._data_keys:
            if k in _NO_STATS or self.features[k]["dtype"] == "bool":
                continue
            v = cols[k]
            if k == POINTS:
                v = v[cols[POINTS_MASK]]                       # real points only: [M, 3]
            out[k] = st.vector_stats(v)
        return out

    def _close_files(self) -> None:
        if self._data_writer is not None:
            self._data_writer.close()
            self._data_writer = None
        for v in self._videos.values():
            v.close()


def _write_json(path: str, obj: Any) -> None:
    with open(path, "w") as f:
        json.dump(obj, f, indent=4)


def _fsync_tree(root: str) -> None:
    """fsync every file under root, so the rename never exposes a folder whose data is not on disk."""
    for d, _, files in os.walk(root):
        for name in files:
            with open(os.path.join(d, name), "rb") as f:
                os.fsync(f.fileno())

