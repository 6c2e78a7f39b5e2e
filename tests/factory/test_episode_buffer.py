"""radar_mjx.episode_buffer: the per-world ring of the last C ticks' records (numpy on cpu, on the
device for mjx), what a recording takes from it, its size from the tasks, and what the factory does
with a recording that outgrows it."""

import dataclasses
import json
import os
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from factory_common import ARGS

from radar_mjx import cli, episode_buffer as eb
from radar_mjx.envs import tasks

W, H, NS, NU, P, NSTATE, CAP = 3, 2, 5, 4, 6, 7, 4


def _one_tick(chunk: int, dtype=np.float32) -> eb.Chunks:
    """Records whose every value says (world, chunk): 100 * world + chunk."""
    v = 100.0 * np.arange(W) + chunk

    def full(*shape, dt=dtype):
        return np.broadcast_to(v.reshape((W,) + (1,) * len(shape)), (W, *shape)).astype(dt)

    return eb.Chunks(sd=full(H, NS), ctrl=full(H, NU), target=full(H, 4, 4), grip=full(H), points=full(P, 3, dt=np.float16),
                     ids=full(P, dt=np.int16), state=full(NSTATE))


def _spec():
    f32 = np.float32
    return eb.spec(W, H, NS, NU, P, NSTATE, f32, f32, f32)


def _filled(on_device: bool, ticks: int) -> eb.Chunks:
    buf = eb.allocate(_spec(), CAP, on_device=on_device)
    write = jax.jit(eb.write, donate_argnums=(0,))
    for k in range(ticks):
        if on_device:
            buf = write(buf, jnp.int32(k % CAP), jax.tree.map(jnp.asarray, _one_tick(k)))
        else:
            buf = eb.write_host(buf, k % CAP, _one_tick(k))
    return buf


@pytest.mark.parametrize("on_device", [False, True])
def test_take_returns_the_worlds_chunks_in_order_with_the_chunk_before(on_device):
    """After 9 ticks in a ring of 4 the last 4 chunks (5..8) are there: a recording of chunks [7, 9)
    gets rows for chunks 6, 7, 8 of its own world, every field."""
    buf = _filled(on_device, ticks=9)
    rows = eb.to_host(eb.take(buf, 2, 7, 9), 3)
    for leaf in jax.tree.leaves(rows):
        assert isinstance(leaf, np.ndarray) and leaf.shape[0] == 3
        assert [float(x) for x in leaf.reshape(3, -1)[:, 0]] == [206.0, 207.0, 208.0]
        assert (leaf.reshape(3, -1) == leaf.reshape(3, -1)[:, :1]).all()


@pytest.mark.parametrize("on_device", [False, True])
def test_a_span_the_ring_no_longer_holds_is_refused(on_device):
    buf = _filled(on_device, ticks=9)
    assert eb.fits(6, 9, CAP) and not eb.fits(5, 9, CAP)
    with pytest.raises(ValueError, match=r"chunks \[5, 9\) no longer fit the episode buffer of 4 chunks"):
        eb.take(buf, 0, 5, 9)


def test_host_and_device_buffers_hold_the_same_values():
    a, b = _filled(False, ticks=6), _filled(True, ticks=6)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(x, np.asarray(y))


def test_a_record_of_another_dtype_or_shape_is_named():
    buf = eb.allocate(_spec(), CAP, on_device=False)
    with pytest.raises(TypeError, match="field 'sd': record float64"):
        eb.write_host(buf, 0, dataclasses.replace(_one_tick(0), sd=_one_tick(0).sd.astype(np.float64)))
    with pytest.raises(ValueError, match=">= 2 chunks"):
        eb.allocate(_spec(), 1, on_device=False)


def test_capacity_covers_the_longest_forward_and_reverse_at_their_timeouts():
    """close_open_box: 2 forward + 2 reverse lid subtasks; each times out at its skill's longest demo
    + slack, plus 2 routing ticks; then homing and the chunk before."""
    durations = {"a": 4.0, "b": 6.0, "c": 3.0}
    lib = types.SimpleNamespace(ids_by_skill=lambda: {"close_lid": ["a", "b"], "open_lid": ["c"]},
                                duration_s=lambda d: durations[d])
    t = tasks.get_task("close_open_box")
    skills = [st.skill for st in (*t.forward, *t.reverse)]
    assert sorted(set(skills)) == ["close_lid", "open_lid"]
    per = {"close_lid": int(np.ceil(int((6.0 + 8.0) / 0.02) / 8)) + 2, "open_lid": int(np.ceil(int((3.0 + 8.0) / 0.02) / 8)) + 2}
    expect = sum(per[s] for s in skills) + int(np.ceil(80 / 8)) + 2
    assert eb.capacity_chunks([(t.forward, t.reverse)], lib, 8, 0.02, 8.0, 80) == expect


@pytest.mark.slow
def test_a_recording_longer_than_the_buffer_is_counted_not_stored(tmp_path, capsys):
    """--episode-buffer-s 2: every recording outgrows 2 s of control; the run ends at its step bound with
    nothing stored, each such recording counted as too_long, and says so once."""
    out = str(tmp_path / "run")
    args = [a for a in ARGS]
    args[args.index("--max-control-steps") + 1] = "880"
    assert cli.main(["generate", *args, "--episode-buffer-s", "2", "--out", out]) == 0
    with open(os.path.join(out, "summary.json")) as f:
        s = json.load(f)
    assert s["episodes_stored"] == 0 and s["too_long"] >= 2, s
    assert s["episode_buffer"]["control_steps"] == 104 and s["episode_buffer"]["bytes_per_world"] > 0
    episodes = os.path.join(out, "episodes")
    assert not os.path.isdir(episodes) or not os.listdir(episodes)
    assert capsys.readouterr().err.count("outgrew the episode buffer") == 1


def test_object_points_are_the_first_points_of_the_object_in_cloud_order():
    """The anchor cloud of a back-to-initial subtask: per world, the first n points of one object in one
    chunk's cloud (as np.nonzero(ids == obj)[:n]), zero-filled past its count, computed where the buffer is."""
    rng = np.random.default_rng(0)
    buf = eb.allocate(_spec(), CAP, on_device=True)
    pts = rng.normal(size=(W, P, 3)).astype(np.float16)
    ids = np.array([[1, 2, 1, 0, 2, 1], [2, 2, 2, 2, 1, 0], [0, 0, 0, 0, 0, 0]], np.int16)
    rec = dataclasses.replace(_one_tick(5), points=pts, ids=ids)
    buf = eb.write(buf, jnp.int32(5 % CAP), jax.tree.map(jnp.asarray, rec))
    got_pts, got_ok = eb.object_points(buf, np.array([5, 5, 5]), np.array([1, 2, 1]), 4)
    assert got_pts.shape == (3, 4, 3) and got_pts.dtype == jnp.float32 and isinstance(got_pts, jax.Array)
    for k, (w, o) in enumerate([(0, 1), (1, 2), (2, 1)]):
        sel = np.nonzero(ids[w] == o)[0][:4]
        want = np.zeros((4, 3), np.float32)
        want[:len(sel)] = pts[w, sel]
        np.testing.assert_array_equal(np.asarray(got_pts[k]), want)
        assert np.asarray(got_ok[k]).tolist() == [i < len(sel) for i in range(4)]
