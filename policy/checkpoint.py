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
    # Greedy sharding in path order; an array larger than a shard is split along axis 0.
    shards: list[dict] = [{}]
    size = 0
    for path, a in arrays.items():
        enc, dtype = _encode(a)
        pieces = [enc]
        if enc.nbytes > max_shard_bytes and enc.ndim > 0:
            rows = max(1, max_shard_bytes // max(1, enc.nbytes // enc.shape[0]))
            pieces = [enc[i:i + rows] for i in range(0, enc.shape[0], rows)]
        entry = {"shape": list(a.shape), "dtype": dtype, "pieces": []}
        for j, piece in enumerate(pieces):
            if size + piece.nbytes > max_shard_bytes and shards[-1]:
                shards.append({})
                size = 0
            key = f"a{len(shards[-1])}"
            shards[-1][key] = piece
            size += piece.nbytes
            entry["pieces"].append([len(shards) - 1, key])
        manifest[path] = entry
    for i, sh in enumerate(shards):
        np.savez(tmp / f"shard_{i:03d}.npz", **sh)
    with open(tmp / "manifest.json", "w") as f:
        json.dump({"step": int(step), "meta": meta or {}, "arrays": manifest}, f)
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
    for old in sorted(root.glob("ckpt_*"))[:-keep] if keep > 0 else []:
        shutil.rmtree(old, ignore_errors=True)
    return final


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
                 dtype: str | None = None) -> Path:
    """One npz with params (optionally cast, e.g. "bfloat16"), the config and meta as JSON."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {}
    dtypes = {}
    for p, leaf in _flatten(params).items():
        a = _to_numpy(leaf, None if dtype is None else (_BF16 if dtype == "bfloat16" else np.dtype(dtype)))
        arrays[p], dtypes[p] = _encode(a)
    header = {"config": config_to_dict(cfg), "meta": meta or {}, "dtypes": dtypes}
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, __header__=np.frombuffer(json.dumps(header).encode(), np.uint8), **arrays)
    os.replace(tmp, path)
    return path


def load_weights(path: str | os.PathLike, *, dtype=np.float32):
    """Read `save_weights` output -> (params tree of numpy arrays in `dtype`, config dict, meta)."""
    with np.load(path) as z:
        header = json.loads(bytes(z["__header__"]).decode())
        flat = {k: _decode(z[k], header["dtypes"][k]).astype(dtype) for k in z.files if k != "__header__"}
    return _unflatten(flat), header["config"], header["meta"]
