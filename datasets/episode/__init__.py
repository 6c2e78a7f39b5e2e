"""One MCAP file per stored trajectory: library demos and generated episodes share this format.

```python
from radar_mjx.datasets.episode import Episode, write_episode, read_episode, inspect_episode
res = write_episode("runs/r0/episodes/episode_000000.mcap", ep)   # atomic; res.message_counts
ep2 = read_episode(res.path)                                       # exact arrays back
info = inspect_episode(res.path)                                   # metadata + counts, no decode
```

File layout (MCAP, zstd chunks; byte-identical for the same `Episode` and encoding, as nothing in it
reads the clock). Two message encodings, both with Foxglove's well-known schema names (viewers pick
the renderer from the name): `protobuf` (the default; Foxglove's protobuf schemas from
foxglove-schemas-protobuf, own radar.* messages, each schema record a FileDescriptorSet:
`protobuf_schemas.py`) and `json` (JSON Schema, `schemas.py`). `encode_episode(ep, encoding)` /
`write_episode(..., encoding=)` choose; `read_episode` reads either (dispatch on the channels'
message encoding; `inspect_episode(...)["encoding"]` names it).

    header            profile "radar.episode"
    metadata "radar.format"  {format, version, num_steps, num_point_steps, scene_xml_sha256,
                              encoding (protobuf files only: a JSON file's record is as it always was)}
    metadata "episode"       Episode.meta, every value a JSON string (validated: REQUIRED_META)
    attachment "scene.xml"   the scene MJCF (optional)
    /task          foxglove.Log             1      the instruction text, at step 0
    /tf            foxglove.FrameTransforms T      all tracked bodies of a step in one message
    /ee_pose       foxglove.PoseInFrame     T      TCP pose (JSON: + exact `matrix`)
    /ee_matrix     radar.Matrix4            T      protobuf only: the exact 4x4 TCP pose
    /joint_states  foxglove.JointStates     T      joint positions
    /gripper       radar.Gripper            T      opening (m), command, exact time_s
    /action        radar.Action             T      H EE targets + H gripper targets per step
    /points        foxglove.PointCloud      Tp     x, y, z float32 + object_id uint32, at points_step
    /replay        radar.ReplayChunk        T//K+1 (optional) state every K steps + the ctrl between
    /vqa           radar.Vqa                1      question, answer, verdict, ground_truth, last step

Per-step messages are logged at `round(time_s * 1e9)` ns. Channel metadata carries names and
shapes (`body_names`, `joint_names`, `num_points`, `dtype`, `shape`, replay sizes) so a reader
knows every array's shape before decoding, and an empty axis (no joints, no bodies) still works.

Exactness: every array reads back identical (values and dtype) to the `Episode` that was written,
in both encodings. Floats travel as protobuf doubles, or as JSON numbers in shortest round-trip
repr (exact for float64) or base64 little-endian bytes. float16 clouds are stored as float32 (an
exact widening, Foxglove has no float16 field type) and narrowed back on read, so they are exact
too; zstd absorbs most of the zero mantissa bits.

The replay record is `/replay` messages, not a `replay.npz` attachment: an npz is a zip that embeds
wall-clock timestamps (the file would no longer be byte-deterministic), the mcap reader does not
check attachment CRCs but does check every chunk's, and the chunk-per-K-steps layout lines up with
the stored states, so a replay audit can start at any stored state.

Modules, one concept each: `model.py` (Episode, Replay, WriteResult, the checks, REQUIRED_META, the
encodings), `writer.py` (encode_episode, the atomic write_episode, the file's layout), `reader.py`
(read_episode, inspect_episode), `json_codec.py` / `protobuf_codec.py` (one encoding's messages, both
ways), `wire.py` (the protobuf wire format built column-wise, for all steps at once), `container.py`
(the MCAP records around the messages, written in bulk), `reference.py` (the message-by-message
encoder with upb objects and mcap's Writer: the specification the fast path equals byte for byte,
used by tests and benchmarks only). This package re-exports the public names.
"""

from .model import (DEFAULT_ENCODING, EPISODE_KINDS, MCAP_ENCODINGS, REQUIRED_META, Episode, EpisodeFormatError, Replay,
                    WriteResult, validate_meta)
from .reader import inspect_episode, read_episode
from .writer import encode_episode, temp_path, write_episode

__all__ = [
    "DEFAULT_ENCODING",
    "EPISODE_KINDS",
    "MCAP_ENCODINGS",
    "REQUIRED_META",
    "Episode",
    "EpisodeFormatError",
    "Replay",
    "WriteResult",
    "encode_episode",
    "inspect_episode",
    "read_episode",
    "temp_path",
    "validate_meta",
    "write_episode",
]
