"""The affordance library: a folder of demo episodes (MCAP) and an index.

    library/
      index.json            {"version": 1, "demos": [{id, skill, task, obj, obj_kind, obj_shape,
                             dest, dest_kind, text, file, num_steps, sha256}, ...]}
      demos/<id>.mcap       one demo = one skill execution, in the episode format (episode.py)

A demo's `meta` carries, besides the episode keys, `subtask` = {skill, obj, obj_id, dest,
dest_id} (dest_id 0 = "initial": back to the start pose, given by `meta["anchor"]` = {pos [3],
quat [4]} of the object's start pose) so that it can be retargeted. Demos recorded anywhere (a
real robot, another simulator) join by `Library.add(path)`: the file is read and validated in
full first; a bad file is refused with an error naming the file and the problem, and the rest
of the library is untouched (the index is rewritten atomically).

`Library.load` validates the index and every listed file (metadata and topic counts, fast);
files that fail are reported in `library.errors` and left out, never crash the load.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import numpy as np

from .episode import Episode, EpisodeFormatError, inspect_episode, read_episode
from .files import write_json_atomic
from .rotations import quat_to_mat
from .waypoints import extract_waypoints

INDEX = "index.json"
VERSION = 1
DEFAULT_ROOT = os.path.join(os.path.dirname(__file__), "library")
DEMO_KEYS = ("skill", "obj", "obj_id", "dest", "dest_id")


@dataclasses.dataclass(frozen=True)
class DemoInfo:
    """Index row of one demo."""

    id: str
    skill: str
    task: str
    obj: str
    obj_kind: str
    obj_shape: str
    dest: str
    dest_kind: str
    text: str
    file: str
    num_steps: int
    sha256: str


class LibraryError(ValueError):
    """A library file or index is unusable; the message names the file and the problem."""


def file_sha256(path: str) -> str:
    """Hex sha256 of a file's bytes, read in 1 MiB blocks (library index and run ledger)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _check_demo_meta(path: str, meta: dict) -> dict:
    sub = meta.get("subtask")
    if not isinstance(sub, dict):
        raise LibraryError(f"{path}: not a library demo: metadata lacks 'subtask'")
    missing = [k for k in DEMO_KEYS if k not in sub]
    if missing:
        raise LibraryError(f"{path}: metadata 'subtask' is missing {missing}")
    ids = {o["id"]: o for o in meta["objects"]}
    if sub["obj_id"] not in ids:
        raise LibraryError(f"{path}: subtask obj_id {sub['obj_id']} is not among the objects")
    if sub["dest_id"] and sub["dest_id"] not in ids:
        raise LibraryError(f"{path}: subtask dest_id {sub['dest_id']} is not among the objects")
    if sub["dest_id"] == 0 and sub["skill"] in ("pick_place", "push") and "anchor" not in meta:
        raise LibraryError(f"{path}: back-to-initial demo lacks meta 'anchor' (the start pose)")
    return sub


def _info_from(path: str, demo_id: str, rel: str) -> DemoInfo:
    info = inspect_episode(path)
    meta = info["meta"]
    if meta["kind"] != "demo":
        raise LibraryError(f"{path}: episode kind is {meta['kind']!r}, expected 'demo'")
    sub = _check_demo_meta(path, meta)
    objs = {o["id"]: o for o in meta["objects"]}
    o = objs[sub["obj_id"]]
    d = objs.get(sub["dest_id"], {"kind": "initial" if sub["dest"] == "initial" else ""})
    return DemoInfo(id=demo_id, skill=sub["skill"], task=meta["task"], obj=sub["obj"], obj_kind=o["kind"],
                    obj_shape=o["shape"], dest=sub["dest"], dest_kind=d["kind"], text=meta["text"], file=rel,
                    num_steps=int(info["num_steps"]), sha256=file_sha256(path))


class Library:
    """A loaded affordance library (see module docstring)."""

    def __init__(self, root: str, demos: list[DemoInfo], errors: list[str]):
        self.root = root
        self._demos = {d.id: d for d in demos}
        self.errors = errors
        self._shapes: dict[str, tuple[float, ...]] = {}
        self._durations: dict[str, np.float32] = {}

    # -- loading ---------------------------------------------------------------------------
    @classmethod
    def load(cls, root: str | None = None, *, verify_hash: bool = False) -> "Library":
        root = os.path.abspath(root or DEFAULT_ROOT)
        index = os.path.join(root, INDEX)
        if not os.path.exists(index):
            return cls(root, [], [])
        try:
            with open(index) as f:
                data = json.load(f)
        except (OSError, json.JSONDecodeError) as e:
            raise LibraryError(f"{index}: cannot read the library index: {e}") from None
        if not isinstance(data, dict) or data.get("version") != VERSION or not isinstance(data.get("demos"), list):
            raise LibraryError(f"{index}: not a version-{VERSION} library index")
        demos, errors = [], []
        for row in data["demos"]:
            try:
                path = os.path.join(root, row["file"])
                d = _info_from(path, row["id"], row["file"])
                if verify_hash and d.sha256 != row.get("sha256"):
                    raise LibraryError(f"{path}: content does not match the index (sha256)")
                demos.append(d)
            except (EpisodeFormatError, LibraryError, KeyError, OSError) as e:
                errors.append(str(e))
        return cls(root, demos, errors)

    # -- queries ---------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._demos)

    def list(self, skill: str | None = None, shape: str | None = None, obj_kind: str | None = None,
             dest_kind: str | None = None) -> list[DemoInfo]:
        """Demos filtered by skill, object shape / kind and destination kind (sorted by id)."""
        out = [d for d in self._demos.values()
               if (skill is None or d.skill == skill) and (shape is None or d.obj_shape == shape)
               and (obj_kind is None or d.obj_kind == obj_kind) and (dest_kind is None or d.dest_kind == dest_kind)]
        return sorted(out, key=lambda d: d.id)

    def ids_by_skill(self) -> dict[str, list[str]]:
        """skill -> demo ids (what the planner validates plans against)."""
        out: dict[str, list[str]] = {}
        for d in sorted(self._demos.values(), key=lambda d: d.id):
            out.setdefault(d.skill, []).append(d.id)
        return out

    def info(self, demo_id: str) -> DemoInfo:
        try:
            return self._demos[demo_id]
        except KeyError:
            raise KeyError(f"no demo {demo_id!r} in {self.root}; {len(self)} demos") from None

    def path(self, demo_id: str) -> str:
        return os.path.join(self.root, self.info(demo_id).file)

    def episode(self, demo_id: str) -> Episode:
        return read_episode(self.path(demo_id))

    def duration_s(self, demo_id: str) -> np.float32:
        """How long a demo takes to imitate (s): the time of its last executor waypoint, float32 as
        the executors' clocks; cached. Whatever the executor's waypoint count, its last waypoint is
        the demo's last step (extract_waypoints always keeps it), so this is the demo's span."""
        if demo_id not in self._durations:
            t = self.episode(demo_id).time_s
            self._durations[demo_id] = np.float32(t[-1] - t[0])
        return self._durations[demo_id]

    def retrieve(self, skill: str, obj_kind: str, dest_kind: str, k: int = 1) -> list[DemoInfo]:
        """Rank demos for a subtask: same skill first, then same object kind, then same destination kind."""
        cands = self.list(skill=skill)
        score = lambda d: (d.obj_kind == obj_kind) * 2 + (d.dest_kind == dest_kind)  # noqa: E731
        return sorted(cands, key=lambda d: (-score(d), d.id))[:k]

    def shape(self, demo_id: str) -> tuple[float, ...]:
        """Shape descriptor of the object a demo moves, from the geometry in the demo's own scene.xml
        (envs.shapes.xml_descriptor; () for a demo without the attachment). Cached per demo."""
        if demo_id not in self._shapes:
            from radar_mjx.envs import shapes

            xml = scene_attachment(self.path(demo_id))
            self._shapes[demo_id] = shapes.xml_descriptor(xml, self.info(demo_id).obj) if xml else ()
        return self._shapes[demo_id]

    def nearest(self, skill: str, dest_kind: str, shape: tuple[float, ...], k: int = 1) -> list[DemoInfo]:
        """Rank demos for a subtask by geometry: same skill; the same destination kind (the motion)
        first; then the object shape nearest `shape` (envs.shapes.distance; within SAME_SHAPE counts as
        equal); then id."""
        from radar_mjx.envs import shapes

        def key(d: DemoInfo):
            ds = self.shape(d.id)
            dist = shapes.distance(ds, shape) if ds and shape else float("inf")
            return (d.dest_kind != dest_kind, dist >= shapes.SAME_SHAPE, dist if dist >= shapes.SAME_SHAPE else 0.0,
                    d.id)

        return sorted(self.list(skill=skill), key=key)[:k]

    # -- writing ---------------------------------------------------------------------------
    def add(self, src: str, demo_id: str | None = None, *, overwrite: bool = False) -> DemoInfo:
        """Import a demo file: validate it fully, copy it in, rewrite the index atomically."""
        src = os.path.abspath(src)
        try:
            ep = read_episode(src)
        except EpisodeFormatError as e:
            raise LibraryError(str(e)) from None
        if ep.meta["kind"] != "demo":
            raise LibraryError(f"{src}: episode kind is {ep.meta['kind']!r}, expected 'demo'")
        _check_demo_meta(src, ep.meta)
        demo_id = demo_id or os.path.splitext(os.path.basename(src))[0]
        if demo_id in self._demos and not overwrite:
            raise LibraryError(f"{src}: a demo with id {demo_id!r} is already in the library")
        rel = os.path.join("demos", f"{demo_id}.mcap")
        dst = os.path.join(self.root, rel)
        os.makedirs(os.path.dirname(dst), exist_ok=True)
        if src != dst:
            tmp = dst + ".tmp-import"
            shutil.copyfile(src, tmp)
            os.replace(tmp, dst)
        info = _info_from(dst, demo_id, rel)
        self._demos[demo_id] = info
        self._write_index()
        return info

    def _write_index(self) -> None:
        os.makedirs(self.root, exist_ok=True)
        rows = [dataclasses.asdict(d) for d in sorted(self._demos.values(), key=lambda d: d.id)]
        write_json_atomic(os.path.join(self.root, INDEX), {"version": VERSION, "demos": rows})


def scene_attachment(path: str) -> str:
    """The scene.xml attachment of an episode file ('' if it has none), without decoding the episode."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        for a in make_reader(f).iter_attachments():
            if a.name == "scene.xml":
                return bytes(a.data).decode()
    return ""


# --- demo -> waypoint arrays (both executors consume these) -------------------------------

def _object_cloud(ep: Episode, step_i: int, obj_id: int, n: int, rng: np.random.Generator):
    pts, ids = ep.points[step_i].astype(np.float32), ep.point_ids[step_i]
    sel = np.nonzero(ids == obj_id)[0]
    out = np.zeros((n, 3), np.float32)
    ok = np.zeros(n, bool)
    if len(sel):
        take = rng.permutation(sel)[:n] if len(sel) >= n else sel
        out[:len(take)] = pts[take]
        ok[:len(take)] = True
    return out, ok


@dataclasses.dataclass(frozen=True)
class Waypoints:
    """Waypoint arrays of a library demo for the executors (world frame, m; L waypoints, Pd points per
    object). T [L, 4, 4] EE poses; grip [L] the command (1 open); t [L] s from the demo start; step
    [L] the steps they are at; obj_pts [L, Pd, 3] / obj_ok [L, Pd]: the manipulated object's cloud at
    the recorded cloud nearest each waypoint; dest_pts / dest_ok: the destination's (for
    back-to-initial demos the object's start-pose cloud: its step-0 cloud moved to `meta["anchor"]`)."""

    T: np.ndarray
    grip: np.ndarray
    t: np.ndarray
    step: np.ndarray
    obj_pts: np.ndarray
    obj_ok: np.ndarray
    dest_pts: np.ndarray
    dest_ok: np.ndarray


def demo_waypoints(ep: Episode, *, L: int, points_per_object: int, seed: int = 0) -> Waypoints:
    """The Waypoints of a library demo: L waypoints (extract_waypoints) with points_per_object
    points per reference object. Both counts are the executor's (policy/retarget_executor.py)."""
    sub = ep.meta["subtask"]
    idx = extract_waypoints(ep.ee_pose, ep.grip_cmd, L)
    rng = np.random.default_rng(seed)
    near = np.abs(ep.points_step[None, :] - idx[:, None]).argmin(1)
    obj = [_object_cloud(ep, int(j), sub["obj_id"], points_per_object, rng) for j in near]
    if sub["dest_id"]:
        dest = [_object_cloud(ep, int(j), sub["dest_id"], points_per_object, rng) for j in near]
    elif "anchor" not in ep.meta:  # lid skills: the box is both the object and the reference
        dest = obj
    else:
        # Anchor: the object's first cloud moved rigidly from its first pose to the start pose.
        name = sub["obj"]
        b = list(ep.body_names).index(name)
        j0 = 0
        p0, q0 = ep.body_pos[ep.points_step[j0], b], ep.body_quat[ep.points_step[j0], b]
        pa, qa = np.asarray(ep.meta["anchor"]["pos"]), np.asarray(ep.meta["anchor"]["quat"])
        R = quat_to_mat(qa) @ quat_to_mat(q0).T
        pts, ok = _object_cloud(ep, j0, sub["obj_id"], points_per_object, rng)
        moved = ((pts - p0) @ R.T + pa).astype(np.float32)
        dest = [(moved, ok)] * L
    return Waypoints(T=ep.ee_pose[idx], grip=ep.grip_cmd[idx], t=ep.time_s[idx] - ep.time_s[0], step=idx,
                     obj_pts=np.stack([o[0] for o in obj]), obj_ok=np.stack([o[1] for o in obj]),
                     dest_pts=np.stack([d[0] for d in dest]), dest_ok=np.stack([d[1] for d in dest]))

