"""Checkpoints as sharded npz files (each <= 16 MiB) plus a JSON manifest; shipped-weight files.

Training checkpoint, one folder per save (written under a temporary name, then renamed, so a
killed process never leaves a half-written checkpoint behind):

    <ckpt_dir>/ckpt_00012000/
        manifest.json      {"step", "meta", "arrays": {path: {"shape", "dtype", "shard", "key"}}}
        shard_000.npz ...  uncompressed npz, each at most `max_shard_bytes`

Trees are nested dicts of arrays (or Python scalars); leaf paths join the keys with "/".
`cast` stores chosen subtrees in another dtype (e.g. the AdamW moments in bfloat16 to halve
their size); bfloat16 is written as its uint16 bit pattern and restored on load. `keep` old
checkpoints are retained.

Shipped weights (`save_weights` / `load_weights`): one npz with the parameters and the model
config as JSON, loadable without the training code.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
from pathlib import Path

import jax
import ml_dtypes
import numpy as np

MAX_SHARD_BYTES = 16 * 2 ** 20
_BF16 = np.dtype(ml_dtypes.bfloat16)


def _flatten(tree, prefix=""):
    out = {}
    if isinstance(tree, dict):
        for k, v in tree.items():
            if "/" in str(k):
                raise ValueError(f"checkpoint keys may not contain '/': {k!r}")
            out.update(_flatten(v, f"{prefix}{k}/"))
        return out
    if tree is None:
        raise ValueError(f"checkpoint: None leaf at {prefix!r}")
    out[prefix[:-1]] = tree
    return out


def _unflatten(flat: dict):
    tree: dict = {}
    for path, v in flat.items():
        node = tree
        parts = path.split("/")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = v
    return tree


def _to_numpy(x, dtype=None) -> np.ndarray:
    a = np.asarray(jax.device_get(x))
    if dtype is not None:
        a = a.astype(dtype)
    return a


def _encode(a: np.ndarray) -> tuple[np.ndarray, str]:
    if a.dtype == _BF16:
        return a.view(np.uint16), "bfloat16"
    return a, str(a.dtype)


def _decode(a: np.ndarray, dtype: str) -> np.ndarray:
    if dtype == "bfloat16":
        return a.view(_BF16)
    return a.astype(dtype, copy=False)


def save(ckpt_dir: str | os.PathLike, tree, *, step: int, meta: dict | None = None,
         cast: dict[str, str] | None = None, max_shard_bytes: int = MAX_SHARD_BYTES, keep: int = 2) -> Path:
    """Write `tree` as checkpoint `ckpt_<step>` under ckpt_dir; returns its folder.

    cast: {path prefix: dtype name}, e.g. {"opt/mu": "bfloat16"}; leaves under a prefix are
    stored in that dtype (and come back in it). Old checkpoints beyond `keep` are deleted.
    """
    root = Path(ckpt_dir)
    root.mkdir(parents=True, exist_ok=True)
    final = root / f"ckpt_{int(step):08d}"
    tmp = root / f".tmp_ckpt_{int(step):08d}_{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    cast = cast or {}
    flat = _flatten(tree)
    arrays, manifest = {}, {}
    for path, leaf in flat.items():
        dt = next((np.dtype(ml_dtypes.bfloat16) if d == "bfloat16" else np.dtype(d)
                   for pre, d in cast.items() if path == pre or path.startswith(pre + "/")), None)
        arrays[path] = _to_numpy(leaf, dt)
    manifest = write_shards(tmp, "shard_{:03d}.npz", arrays, max_shard_bytes)
    with open(tmp / "manifest.json", "w") as f:
        json.dump({"step": int(step), "meta": meta or {}, "arrays": manifest}, f)
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
    for old in sorted(root.glob("ckpt_*"))[:-keep] if keep > 0 else []:
        shutil.rmtree(old, ignore_errors=True)
    return final


def _plan_shards(arrays: dict, budget: int):
    """Greedy sharding in path order; an array larger than a shard is split along axis 0.
    Returns (shards: list of {key: array}, manifest: {path: {"shape", "dtype", "pieces"}})."""
    shards: list[dict] = [{}]
    size = 0
    manifest = {}
    for path, a in arrays.items():
        enc, dtype = _encode(a)
        pieces = [enc]
        if enc.nbytes > budget and enc.ndim > 0:
            rows = max(1, budget // max(1, enc.nbytes // max(enc.shape[0], 1)))
            pieces = [enc[i:i + rows] for i in range(0, enc.shape[0], rows)]
        entry = {"shape": list(a.shape), "dtype": dtype, "pieces": []}
        for piece in pieces:
            if size + piece.nbytes > budget and shards[-1]:
                shards.append({})
                size = 0
            key = f"a{len(shards[-1])}"
            shards[-1][key] = piece
            size += piece.nbytes
            entry["pieces"].append([len(shards) - 1, key])
        manifest[path] = entry
    return shards, manifest


def write_shards(folder: Path, name: str, arrays: dict, max_file_bytes: int = MAX_SHARD_BYTES,
                 extra0: dict | None = None) -> dict:
    """Write arrays as uncompressed npz files `name.format(i)` in folder, each at most
    max_file_bytes ON DISK (npz headers and zip entries included: the written sizes are measured
    and the arrays re-split with a smaller budget until every file fits). extra0: arrays added to
    file 0 (e.g. a JSON header). Returns the manifest {path: {"shape", "dtype", "pieces"}}."""
    folder = Path(folder)
    budget = max_file_bytes - 256 * 1024
    for _ in range(8):
        shards, manifest = _plan_shards(arrays, budget)
        for old in folder.glob(name.replace("{:03d}", "*")):
            old.unlink()
        sizes = []
        for i, sh in enumerate(shards):
            f = folder / name.format(i)
            np.savez(f, **({**(extra0 or {}), **sh} if i == 0 else sh))
            sizes.append(f.stat().st_size)
        if max(sizes) <= max_file_bytes:
            return manifest
        budget -= max(sizes) - max_file_bytes + 64 * 1024
    raise RuntimeError(f"could not shard under {max_file_bytes} bytes per file")


def load(path: str | os.PathLike) -> tuple[dict, int, dict]:
    """Read a checkpoint folder -> (tree of numpy arrays, step, meta)."""
    path = Path(path)
    with open(path / "manifest.json") as f:
        man = json.load(f)
    shards: dict[int, np.lib.npyio.NpzFile] = {}
    flat = {}
    try:
        for p, entry in man["arrays"].items():
            parts = []
            for si, key in entry["pieces"]:
                if si not in shards:
                    shards[si] = np.load(path / f"shard_{si:03d}.npz")
                parts.append(shards[si][key])
            a = parts[0] if len(parts) == 1 else np.concatenate(parts, 0)
            flat[p] = _decode(a, entry["dtype"]).reshape(entry["shape"])
    finally:
        for z in shards.values():
            z.close()
    return _unflatten(flat), int(man["step"]), man["meta"]


def latest(ckpt_dir: str | os.PathLike) -> Path | None:
    """The newest complete checkpoint folder under ckpt_dir, or None."""
    root = Path(ckpt_dir)
    if not root.is_dir():
        return None
    done = [p for p in sorted(root.glob("ckpt_*")) if (p / "manifest.json").exists()]
    return done[-1] if done else None


def files_size(path: str | os.PathLike) -> dict[str, int]:
    """Bytes per file of a checkpoint folder."""
    return {p.name: p.stat().st_size for p in sorted(Path(path).iterdir())}


# ----------------------------------------------------------------------------------------------
# Shipped weights
# ----------------------------------------------------------------------------------------------


def config_to_dict(cfg) -> dict:
    return dataclasses.asdict(cfg)


def config_from_dict(cls, d: dict):
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items() if k in fields}
    return cls(**kw)


def save_weights(path: str | os.PathLike, params: dict, cfg, meta: dict | None = None,
                 dtype: str | None = None, max_file_bytes: int = MAX_SHARD_BYTES) -> Path:
    """Shipped weights: params (optionally cast, e.g. "bfloat16"), the config and meta as JSON.

    Written as `path` (the header and the first arrays) plus `<stem>.part1.npz`, ... beside it
    when one file would exceed max_file_bytes on disk (every file is measured after writing).
    bfloat16 IP-S weights (7.56M params) are ~15 MB: one file. Returns `path`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {}
    for p, leaf in _flatten(params).items():
        arrays[p] = _to_numpy(leaf, None if dtype is None else (_BF16 if dtype == "bfloat16" else np.dtype(dtype)))
    tmpdir = path.parent / f".tmp_weights_{path.stem}_{os.getpid()}"
    if tmpdir.exists():
        shutil.rmtree(tmpdir)
    tmpdir.mkdir()
    name = path.stem + ".part{:03d}.npz"
    header = {"config": config_to_dict(cfg), "meta": meta or {}}
    # The header names the pieces; it is written with file 0, so plan first, then write.
    pad = np.zeros(512 * 1024, np.uint8)             # room for the header within file 0's budget
    man = write_shards(tmpdir, name, {"__pad__": pad, **arrays}, max_file_bytes)
    man.pop("__pad__")
    n_files = 1 + max(si for e in man.values() for si, _ in e["pieces"])
    files = [path.name] + [path.stem + f".part{i}.npz" for i in range(1, n_files)]
    header["n_files"], header["arrays"] = n_files, man
    hb = np.frombuffer(json.dumps(header).encode(), np.uint8)
    for i in range(n_files):
        src = tmpdir / name.format(i)
        with np.load(src) as z:
            content = {k: z[k] for k in z.files if k != "a0" or i != 0}
        if i == 0:
            content = {k: v for k, v in content.items()}
            content["__header__"] = hb
        np.savez(tmpdir / f"final{i}.npz", **content)
    for i in range(n_files):
        if (tmpdir / f"final{i}.npz").stat().st_size > max_file_bytes:
            raise RuntimeError(f"weights file {files[i]} exceeds {max_file_bytes} bytes")
    for i in range(n_files - 1, -1, -1):              # parts first, the header file last
        os.replace(tmpdir / f"final{i}.npz", path.parent / files[i])
    for stale in path.parent.glob(path.stem + ".part*.npz"):
        if stale.name not in files:
            stale.unlink()
    shutil.rmtree(tmpdir, ignore_errors=True)
    return path


def _part_files(path: Path, n_files: int) -> list[Path]:
    """`path` itself, then `<stem>.part1.npz` ... beside it (names follow the header file, so a
    single-file set may be copied or renamed freely; a split set is copied with its parts)."""
    return [path] + [path.parent / f"{path.stem}.part{i}.npz" for i in range(1, n_files)]


def weight_files(path: str | os.PathLike) -> list[Path]:
    """The files of a shipped-weight set (the header file first)."""
    path = Path(path)
    with np.load(path) as z:
        header = json.loads(bytes(z["__header__"]).decode())
    return _part_files(path, int(header.get("n_files", 1)))


def load_weights(path: str | os.PathLike, *, dtype=np.float32):
    """Read `save_weights` output -> (params tree of numpy arrays in `dtype`, config dict, meta).
    Reads single-file weights of earlier versions (arrays by path, a "dtypes" map) as well."""
    path = Path(path)
    with np.load(path) as z:
        header = json.loads(bytes(z["__header__"]).decode())
        if "arrays" not in header:                   # the earlier one-file layout
            flat = {k: _decode(z[k], header["dtypes"][k]).astype(dtype) for k in z.files if k != "__header__"}
            return _unflatten(flat), header["config"], header["meta"]
    files = _part_files(path, int(header["n_files"]))
    opened = [np.load(f) for f in files]
    try:
        flat = {}
        for p, entry in header["arrays"].items():
            parts = [opened[si][key] for si, key in entry["pieces"]]
            a = parts[0] if len(parts) == 1 else np.concatenate(parts, 0)
            flat[p] = _decode(a, entry["dtype"]).reshape(entry["shape"]).astype(dtype)
    finally:
        for z in opened:
            z.close()
    return _unflatten(flat), header["config"], header["meta"]
