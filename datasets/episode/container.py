"""The MCAP container of an episode file, written in bulk: every message of the file at once.

`write_mcap(layout, table)` gives the bytes `mcap.writer.Writer` writes for the same records (its
chunking, indexes, statistics and summary, zstd chunks, CRCs on), with the per-message work
(Message and MessageIndex records, chunk statistics) done in numpy instead of one Python call
chain per message; the records written once per file are mcap's own record classes.
`reference.py` writes the same file with `mcap.writer.Writer` message by message; the tests
compare the two byte for byte.

The file, in order: magic, Header; the Metadata records, then the Attachment (each indexed);
chunks: the first starts with the Schema and Channel records in registration order, a chunk is
closed after the first message that takes it past `chunk_size` bytes (and at the end), each
followed by one MessageIndex per channel in the order the channels first appear in it; DataEnd;
the summary (schemas, channels, statistics, chunk, attachment and metadata indexes, each group
listed in a SummaryOffset), Footer (summary CRC), magic.
"""

from __future__ import annotations

import dataclasses
import struct
import zlib
from typing import Iterable, Iterator

import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (Attachment, AttachmentIndex, Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, Metadata,
                          MetadataIndex, Schema, Statistics, SummaryOffset)

MAGIC = b"\x89MCAP0\r\n"
# Message record header: opcode, record length, channel id, sequence, log time, publish time (31 bytes).
_MESSAGE_HEADER = np.dtype([("op", "u1"), ("len", "<u8"), ("channel", "<u2"), ("sequence", "<u4"),
                            ("log_time", "<u8"), ("publish_time", "<u8")])
_INDEX_HEAD = struct.Struct("<BQHI")   # MessageIndex: opcode, record length, channel id, entries' byte length


@dataclasses.dataclass(frozen=True)
class Layout:
    """Everything of a file but its messages. `registration`: the Schema and Channel records in the
    order they are registered (ids 1, 2, ... of each kind); `metadata`: (name, {key: value}) records
    in write order; `attachment`: written after the metadata, or None."""

    profile: str
    library: str
    registration: tuple
    metadata: tuple
    attachment: Attachment | None = None

    @property
    def schemas(self) -> list[Schema]:
        return [r for r in self.registration if isinstance(r, Schema)]

    @property
    def channels(self) -> list[Channel]:
        return [r for r in self.registration if isinstance(r, Channel)]


@dataclasses.dataclass(frozen=True)
class MessageTable:
    """The N messages of a file in file order (log times never decrease): channel id [N], log time
    [N] ns (also the publish time), sequence [N] (per channel 0, 1, ...), payloads: N bytes-likes."""

    channel: np.ndarray
    log_time: np.ndarray
    sequence: np.ndarray
    payloads: list

    def lengths(self) -> np.ndarray:
        return np.fromiter(map(len, self.payloads), np.int64, len(self.payloads))


@dataclasses.dataclass(frozen=True)
class TopicMessages:
    """One topic's messages in its own order, for `merge_topics`: message i is payload bytes
    flat[offsets[i]:offsets[i + 1]], logged at log_time[i]; it goes into the file at position
    (slot[i], rank) in (slot, rank) order (slot: the control step, rank: the topic's place in a step,
    one for the topic or [n])."""

    topic: str
    slot: np.ndarray
    rank: int | np.ndarray
    log_time: np.ndarray
    flat: bytes
    offsets: np.ndarray


def merge_topics(channel_of: dict[str, int], topics: list[TopicMessages]) -> MessageTable:
    """Interleave per-topic messages into file order ((slot, rank), each topic's order kept)."""
    slot = np.concatenate([t.slot for t in topics]).astype(np.int64)
    rank = np.concatenate([np.broadcast_to(np.asarray(t.rank, np.int64), t.slot.shape) for t in topics])
    order = np.lexsort((rank, slot))
    views = []
    for t in topics:
        mv = memoryview(t.flat)
        o = t.offsets.tolist()
        views.extend(mv[a:b] for a, b in zip(o[:-1], o[1:]))
    return MessageTable(
        channel=np.concatenate([np.full(len(t.slot), channel_of[t.topic], np.int64) for t in topics])[order],
        log_time=np.concatenate([t.log_time for t in topics]).astype(np.int64)[order],
        sequence=np.concatenate([np.arange(len(t.slot), dtype=np.int64) for t in topics])[order],
        payloads=[views[i] for i in order.tolist()])


def table_from_messages(channel_of: dict[str, int], items: Iterable[tuple[str, int, bytes]]) -> MessageTable:
    """A MessageTable from (topic, log_time, data) in file order (sequence counted per topic)."""
    seq: dict[str, int] = {}
    chans, times, seqs, datas = [], [], [], []
    for topic, t, data in items:
        chans.append(channel_of[topic])
        times.append(t)
        seqs.append(seq.get(topic, 0))
        seq[topic] = seqs[-1] + 1
        datas.append(data)
    return MessageTable(np.array(chans, np.int64), np.array(times, np.int64), np.array(seqs, np.int64), datas)


def _chunk_bounds(rec_len: np.ndarray, first: int, chunk_size: int) -> Iterator[tuple[int, int]]:
    """[a, b) message ranges of the chunks: a chunk (the first holding `first` bytes of schema and
    channel records) is closed after the message that takes its size past chunk_size."""
    ends = np.cumsum(rec_len)
    a, base, pre = 0, 0, first
    while a < len(rec_len):
        b = int(np.searchsorted(ends, chunk_size - pre + base, side="right")) + 1
        b = min(max(b, a + 1), len(rec_len))
        yield a, b
        a, base, pre = b, int(ends[b - 1]), 0


def _message_indexes(channel: np.ndarray, log_time: np.ndarray, offset: np.ndarray) -> list[tuple[int, bytes]]:
    """(channel id, MessageIndex record) per channel of a chunk, in the order channels first appear."""
    ids, first = np.unique(channel, return_index=True)
    out = []
    for c in ids[np.argsort(first)].tolist():
        sel = channel == c
        entries = np.stack([log_time[sel], offset[sel]], axis=1).astype("<u8").tobytes()
        out.append((c, _INDEX_HEAD.pack(Opcode.MESSAGE_INDEX, 6 + len(entries), c, len(entries)) + entries))
    return out


def _record(rec) -> bytes:
    rb = RecordBuilder()
    rec.write(rb)
    return rb.end()


def write_mcap(layout: Layout, table: MessageTable, chunk_size: int) -> bytes:
    """The file's bytes: what mcap.writer.Writer(chunk_size=chunk_size, compression=ZSTD) writes
    for start(profile, library), the registrations, add_metadata / add_attachment in layout order,
    then add_message for each row of `table`, then finish()."""
    out = bytearray(MAGIC)
    out += _record(Header(layout.profile, layout.library))
    meta_index, att_index = [], []
    for name, md in layout.metadata:
        rec = _record(Metadata(name=name, metadata=md))
        meta_index.append(MetadataIndex(offset=len(out), length=len(rec), name=name))
        out += rec
    if layout.attachment is not None:
        a = layout.attachment
        rec = _record(a)
        att_index.append(AttachmentIndex(offset=len(out), length=len(rec), create_time=a.create_time,
                                         log_time=a.log_time, data_size=len(a.data), name=a.name,
                                         media_type=a.media_type))
        out += rec
    preamble = b"".join(_record(r) for r in layout.registration)
    lengths = table.lengths()
    head = np.empty(len(lengths), _MESSAGE_HEADER)
    head["op"], head["len"] = Opcode.MESSAGE, 22 + lengths
    head["channel"], head["sequence"] = table.channel, table.sequence
    head["log_time"] = head["publish_time"] = table.log_time
    rec_len = 31 + lengths
    chunk_index = []
    for a, b in _chunk_bounds(rec_len, len(preamble), chunk_size):
        chunk_index.append(_chunk(out, b"" if chunk_index else preamble, memoryview(head[a:b].tobytes()),
                                  table.payloads[a:b], rec_len[a:b], table.channel[a:b], table.log_time[a:b]))
    out += _record(DataEnd(0))
    _summary(out, layout, table, chunk_index, att_index, meta_index)
    return bytes(out)


def _chunk(out: bytearray, first: bytes, heads: memoryview, payloads: list, rec_len: np.ndarray,
           channel: np.ndarray, log_time: np.ndarray) -> ChunkIndex:
    """Append one Chunk (records `first`, then message i = heads[31 i:31 i + 31] + payloads[i])
    and its MessageIndex records to `out`; returns its ChunkIndex."""
    n = len(payloads)
    pieces: list = [None] * (2 * n + 1)
    pieces[0] = first
    pieces[1::2] = [heads[31 * i:31 * i + 31] for i in range(n)]
    pieces[2::2] = payloads
    data = b"".join(pieces)
    local = np.full(n, len(first), np.int64)          # each message record's offset in the chunk
    local[1:] += np.cumsum(rec_len[:-1])
    chunk = Chunk(compression="zstd", data=zstandard.compress(data), message_start_time=int(log_time.min()),
                  message_end_time=max(0, int(log_time.max())), uncompressed_crc=zlib.crc32(data),
                  uncompressed_size=len(data))
    start = len(out)
    out += _record(chunk)
    idx_start = len(out)
    offsets = {}
    for c, rec in _message_indexes(channel, log_time, local):
        offsets[c] = len(out)
        out += rec
    return ChunkIndex(message_start_time=chunk.message_start_time, message_end_time=chunk.message_end_time,
                      chunk_start_offset=start, chunk_length=idx_start - start, message_index_offsets=offsets,
                      message_index_length=len(out) - idx_start, compression="zstd",
                      compressed_size=len(chunk.data), uncompressed_size=len(data))


def _summary(out: bytearray, layout: Layout, table: MessageTable, chunk_index, att_index, meta_index) -> None:
    """Append the summary section, the Footer and the closing magic to `out`."""
    ids, first = np.unique(table.channel, return_index=True)
    order = np.argsort(first)
    counts = np.bincount(table.channel)
    stats = Statistics(attachment_count=len(att_index), channel_count=len(layout.channels),
                       channel_message_counts={int(c): int(counts[c]) for c in ids[order]},
                       chunk_count=len(chunk_index), message_count=len(table.payloads),
                       message_start_time=int(table.log_time.min()) if len(table.log_time) else 0,
                       message_end_time=max(0, int(table.log_time.max())) if len(table.log_time) else 0,
                       metadata_count=len(meta_index), schema_count=len(layout.schemas))
    start = len(out)
    summary = bytearray()
    groups = []
    for opcode, records in ((Opcode.SCHEMA, layout.schemas), (Opcode.CHANNEL, layout.channels),
                            (Opcode.STATISTICS, [stats]), (Opcode.CHUNK_INDEX, chunk_index),
                            (Opcode.ATTACHMENT_INDEX, att_index), (Opcode.METADATA_INDEX, meta_index)):
        g = len(summary)
        for r in records:
            summary += _record(r)
        groups.append(SummaryOffset(group_opcode=opcode, group_start=start + g, group_length=len(summary) - g))
    offset_start = start + len(summary)
    for g in groups:
        summary += _record(g)
    crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, start, offset_start), zlib.crc32(summary))
    out += summary
    out += _record(Footer(summary_start=start, summary_offset_start=offset_start, summary_crc=crc))
    out += MAGIC
