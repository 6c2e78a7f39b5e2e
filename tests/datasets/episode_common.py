"""Shared helpers of the episode-format tests: a synthetic episode, and every message of a file
decoded the way a viewer decodes it."""

import json

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, json_format, message_factory
from mcap.reader import make_reader

from radar_mjx.datasets.episode import Episode, Replay


def _rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _make_episode(T=250, P=512, B=12, J=9, H=0, point_every=1, K=10, points_dtype=np.float32,
                  seed=0, replay=True, scene=True, kind="forward") -> Episode:
    """A synthetic episode with every field filled by seeded noise (shapes as the factory's)."""
    rng = np.random.default_rng(seed)
    ee = np.tile(np.eye(4), (T, 1, 1))
    ee[:, :3, :3] = np.stack([_rot_z(a) for a in rng.uniform(-3, 3, T)])
    ee[:, :3, 3] = rng.normal(size=(T, 3))
    quat = rng.normal(size=(T, B, 4))
    quat /= np.linalg.norm(quat, axis=-1, keepdims=True)
    Tp = len(range(0, T, point_every))
    act_shape = (T, H) if H else (T,)
    act = np.tile(np.eye(4), act_shape + (1, 1))
    act[..., :3, 3] = rng.normal(size=act_shape + (3,))
    objects = [{"id": i, "name": f"obj{i}", "kind": "block", "shape": "cuboid",
                "label": f"block {i}"} for i in (1, 2, 3)]
    meta = {
        "kind": kind, "task": "push_block", "skills": ["push"], "text": "push the red block",
        "world": 3, "seed": 42 + seed, "episode_index": 7, "loop_index": 1,
        "fsm_path": ["A", "B", "C", "D"], "engine": "cpu",
        "versions": {"radar_mjx": "0.1.0", "mujoco": "3.3"},
        "vqa": {"question": "Is the block at the goal?", "answer": "Yes, it is.", "verdict": True},
        "ground_truth": True, "objects": objects, "relevant_ids": [1, 3],
        "note": {"free": ["extra keys are kept"]},
    }
    rep = None
    if replay:
        rep = Replay(ctrl=rng.normal(size=(T, 8)), states=rng.normal(size=(T // K + 1, 61)),
                     state_every_k=K, state_spec=8191, substeps=10,
                     mocap_pos=rng.normal(size=(1, 3)), mocap_quat=np.array([[1.0, 0, 0, 0]]))
    return Episode(
        meta=meta,
        time_s=np.arange(T) * 0.02,
        ee_pose=ee,
        gripper=rng.uniform(0, 0.08, T),
        grip_cmd=rng.uniform(0, 1, T),
        joint_pos=rng.normal(size=(T, J)),
        joint_names=tuple(f"joint{j}" for j in range(J)),
        body_pos=rng.normal(size=(T, B, 3)),
        body_quat=quat,
        body_names=tuple(f"body{b}" for b in range(B)),
        points=rng.normal(size=(Tp, P, 3)).astype(points_dtype),
        point_ids=rng.integers(0, 4, size=(Tp, P)),
        points_step=np.arange(0, T, point_every),
        action_ee=act,
        action_grip=rng.uniform(0, 1, act_shape),
        replay=rep,
        scene_xml="<mujoco model='synthetic'><worldbody/></mujoco>" if scene else None,
    )


def _decoded_messages(path):
    """[(topic, log_time, message as a dict)] of every message, CRCs checked. Protobuf messages are
    decoded with classes built from the file's own FileDescriptorSets (as a viewer does), not ours."""
    classes, out = {}, []
    with open(path, "rb") as f:
        for schema, ch, msg in make_reader(f, validate_crcs=True).iter_messages():
            if ch.message_encoding == "json":
                assert schema.encoding == "jsonschema"
                out.append((ch.topic, msg.log_time, json.loads(msg.data)))
                continue
            assert (ch.message_encoding, schema.encoding) == ("protobuf", "protobuf")
            if schema.id not in classes:
                pool = descriptor_pool.DescriptorPool()
                for fd in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
                    pool.Add(fd)
                classes[schema.id] = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
            m = classes[schema.id].FromString(msg.data)
            out.append((ch.topic, msg.log_time, json_format.MessageToDict(
                m, preserving_proto_field_name=True, use_integers_for_enums=True,
                always_print_fields_with_no_presence=True)))
    return out
