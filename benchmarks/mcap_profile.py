"""Where the CPU of encoding an episode goes, old encoder against new (used by mcap_encoding.py).

Stages per episode (process CPU, median of repeats, mean over episodes): `checks` (Episode
__post_init__, run again by encode_episode), `messages` (old: the per-message generator; new:
`message_table`), `zstd` (every `zstandard.compress` call, timed by wrapping it), `sha256`, and
`container` = the whole encode minus those (MCAP records, indexes, statistics, joins). Per topic:
the old generator's time attributed to the topic of each message it yields, with `serialise` (upb
SerializeToString, or json.dumps for JSON) the part of it spent serialising; these are measured
with perf_counter (process_time costs ~6 us a call on this VM, more than a message) and scaled so
that the topics add up to the `messages` stage's CPU. The new protobuf topic builders are timed one
by one (process CPU).
"""

from __future__ import annotations

import contextlib
import hashlib
import statistics
import time

import lz4.frame
import zstandard

REPEATS = 3


def _cpu(fn, repeats: int = REPEATS) -> float:
    out = []
    for _ in range(repeats):
        t = time.process_time()
        fn()
        out.append(time.process_time() - t)
    return statistics.median(out)


@contextlib.contextmanager
def _timed(owner, name: str, acc: dict, key: str, clock=time.process_time):
    """Wrap owner.name so that its time on `clock` adds up in acc[key]."""
    real = getattr(owner, name)

    def wrapper(*a, **k):
        t = clock()
        try:
            return real(*a, **k)
        finally:
            acc[key] = acc.get(key, 0.0) + clock() - t

    setattr(owner, name, wrapper)
    try:
        yield
    finally:
        setattr(owner, name, real)


def _per_topic(messages, owner, ser_name: str, cpu_s: float) -> dict:
    """The time between yields of the (topic, t, data) generator messages() by yielded topic, and
    the part of it in owner.ser_name ("serialise"): per-key medians of REPEATS passes, scaled to
    add up to cpu_s."""
    passes = []
    for _ in range(REPEATS):
        acc: dict = {}
        with _timed(owner, ser_name, acc, "serialise", clock=time.perf_counter):
            t = time.perf_counter()
            for topic, _, _ in messages():
                now = time.perf_counter()
                acc[topic] = acc.get(topic, 0.0) + now - t
                t = now
        passes.append(acc)
    med = {k: statistics.median(p.get(k, 0.0) for p in passes) for k in passes[0]}
    scale = cpu_s / max(1e-12, sum(v for k, v in med.items() if k != "serialise"))
    return {k: v * scale for k, v in med.items()}


def _stages(encode, check, messages, data: bytes) -> dict:
    zstd: dict = {}
    total = _cpu(encode)
    with _timed(zstandard, "compress", zstd, "zstd"):
        encode()
    out = {"total": total, "checks": _cpu(check), "messages": _cpu(messages), "zstd": zstd.get("zstd", 0.0),
           "sha256": _cpu(lambda: hashlib.sha256(data).hexdigest())}
    out["container"] = total - sum(v for k, v in out.items() if k != "total")
    return out


def _mean(dicts: list[dict]) -> dict:
    keys = list(dict.fromkeys(k for d in dicts for k in d))
    return {k: sum(d.get(k, 0.0) for d in dicts) / len(dicts) for k in keys}


def breakdown(old, old_eps: list, new_eps: list, encoding: str) -> dict:
    """{"old": {stages, topics}, "new": {stages, topics}}, CPU-s per episode over the sample."""
    from radar_mjx.datasets.episode import encode_episode
    from radar_mjx.datasets.episode import json_codec, protobuf_codec, writer

    old_codec = old.model.CODECS[encoding]()
    ser_name = "_ser" if encoding == "protobuf" else "_dumps"
    res = {"old": {"stages": [], "topics": []}, "new": {"stages": [], "topics": []}}
    for o, ep in zip(old_eps, new_eps):
        data = encode_episode(ep, encoding)[0]
        res["old"]["stages"].append(_stages(lambda: old.encode_episode(o, encoding), o.__post_init__,
                                            lambda: list(old_codec.messages(o)), data))
        cpu = res["old"]["stages"][-1]["messages"]
        res["old"]["topics"].append(_per_topic(lambda: old_codec.messages(o), old_codec, ser_name, cpu))

        channel_of = writer.layout(ep, encoding)[1]
        codec = protobuf_codec if encoding == "protobuf" else json_codec
        res["new"]["stages"].append(_stages(lambda: encode_episode(ep, encoding), ep.__post_init__,
                                            lambda: codec.message_table(ep, channel_of), data))
        topics = {}
        if encoding == "protobuf":
            topics["step arrays"] = _cpu(lambda: protobuf_codec.steps_context(ep))
            c = protobuf_codec.steps_context(ep)
            for t, build in protobuf_codec.TOPIC_BUILDERS.items():
                if (t == "/points" and c.arrays.packed is None) or (t == "/replay" and ep.replay is None):
                    continue
                topics[t] = _cpu(lambda: build(ep, c))
        else:
            topics = _per_topic(lambda: json_codec.messages(ep), json_codec, "_dumps", res["new"]["stages"][-1]["messages"])
        res["new"]["topics"].append(topics)
    return {v: {k: _mean(x) for k, x in r.items()} for v, r in res.items()}


def compression_options(eps: list) -> dict:
    """CPU-s and bytes per episode of compressing the new encoder's chunk data other ways (a
    different setting changes the file bytes: information only; zstd-3 is what the files use)."""
    from radar_mjx.datasets.episode import encode_episode

    chunks: dict = {}
    per_ep = []
    for ep in eps:
        seen: list = []
        real = zstandard.compress

        def grab(data, *a, _seen=seen, _real=real):
            _seen.append(bytes(data))
            return _real(data, *a)

        zstandard.compress = grab
        try:
            encode_episode(ep)
        finally:
            zstandard.compress = real
        per_ep.append(seen)
    options = {"zstd-1": lambda d: zstandard.compress(d, 1), "zstd-3 (files)": lambda d: zstandard.compress(d, 3),
               "zstd-6": lambda d: zstandard.compress(d, 6), "lz4": lz4.frame.compress,
               "none": bytes}
    for name, fn in options.items():
        cpu = [_cpu(lambda: [fn(d) for d in seen]) for seen in per_ep]
        size = [sum(len(fn(d)) for d in seen) for seen in per_ep]
        chunks[name] = {"cpu_s_per_episode": sum(cpu) / len(cpu), "bytes_per_episode": sum(size) / len(size)}
    return chunks
