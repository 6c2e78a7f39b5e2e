"""The protobuf wire format of fixed-layout messages, built for many messages at once with numpy.

A message's bytes are the concatenation of its fields in field-number order (what upb, protobuf's
Python backend, writes). `Rows` holds N messages (or parts of them) as byte matrices [N, w] with
keep masks [N, w]: row n of a part is `data[n][keep[n]]`. Parts join left to right (`cat`), a
submessage is its tag, its length and its bytes (`sub`), so a whole topic's messages come out of a
few array operations instead of N message objects. The rules that give upb's exact bytes (proto3):

- a singular double is written iff its 8 bytes are not all zero (so -0.0 is written, 0.0 is not),
  except a proto3 `optional` one (foxglove.JointState's position), written whenever set;
- a singular varint (uint32, int64, enum) is written iff it is not 0; a string iff it is not empty;
- a set submessage is always written, even empty (tag, length 0);
- a repeated double is packed: tag, byte length, raw little-endian doubles; absent when empty.

tests/datasets/test_episode_fast.py checks every topic byte for byte against upb messages.
"""

from __future__ import annotations

import dataclasses

import numpy as np

_U8 = np.uint8
WIRE_VARINT, WIRE_I64, WIRE_LEN = 0, 1, 2     # wire types: varint, 64-bit, length-delimited
_BULK = 1024   # a last part at least this wide and all kept is joined row by row (Rows.flat)


@dataclasses.dataclass(frozen=True)
class Rows:
    """N byte strings, kept as parts joined left to right (joined once, by `flat` or `grouped`):
    each part is data [N, w] uint8 and keep [N, w] bool, or None where every byte is kept."""

    n: int
    parts: tuple = ()

    @classmethod
    def of(cls, data: np.ndarray, keep: np.ndarray | None = None) -> "Rows":
        return cls(data.shape[0], ((data, keep),) if data.shape[1] else ())

    def lengths(self) -> np.ndarray:
        """[N] int64, the byte length of each row."""
        out = np.zeros(self.n, np.int64)
        fixed = 0
        for data, keep in self.parts:
            if keep is None:
                fixed += data.shape[1]
            else:
                out += keep.sum(axis=1, dtype=np.int64)
        return out + fixed

    def _joined(self) -> tuple[np.ndarray, np.ndarray | None]:
        if not self.parts:
            return np.zeros((self.n, 0), _U8), None
        data = np.concatenate([d for d, _ in self.parts], axis=1)
        if all(k is None for _, k in self.parts):
            return data, None
        keep = np.concatenate([np.broadcast_to(True, d.shape) if k is None else k for d, k in self.parts], axis=1)
        return data, keep

    def grouped(self, k: int) -> "Rows":
        """Rows [N] -> [N // k]: k consecutive rows joined (the repeated fields of a message)."""
        if k < 1 or self.n % k:
            raise ValueError(f"grouped: {self.n} rows do not split into groups of {k}")
        data, keep = self._joined()
        m = self.n // k
        return Rows.of(data.reshape(m, -1), None if keep is None else keep.reshape(m, -1))

    def flat(self) -> tuple[memoryview, np.ndarray]:
        """(every row's bytes joined, offsets [N + 1] int64): row n is flat[offsets[n]:offsets[n + 1]]."""
        offsets = np.zeros(self.n + 1, np.int64)
        lengths = self.lengths()
        np.cumsum(lengths, out=offsets[1:])
        tail, tail_keep = self.parts[-1] if self.parts else (None, False)
        if tail_keep is None and tail.shape[1] >= _BULK:
            # A wide all-kept last part (a point cloud): join row by row instead of masking its bytes.
            head = Rows(self.n, self.parts[:-1])
            hf, ho = head.flat()
            ho = ho.tolist()
            pieces: list = [None] * (2 * self.n)
            pieces[0::2] = [hf[a:b] for a, b in zip(ho[:-1], ho[1:])]
            pieces[1::2] = list(np.ascontiguousarray(tail))
            return memoryview(b"".join(pieces)), offsets
        data, keep = self._joined()
        return memoryview(data.reshape(-1) if keep is None else data[keep]), offsets


def varint_bytes(v: int) -> bytes:
    """One non-negative int as a protobuf varint."""
    out = bytearray()
    while True:
        b, v = v & 0x7F, v >> 7
        out.append(b | (0x80 if v else 0))
        if not v:
            return bytes(out)


def tag(field: int, wire: int) -> bytes:
    return varint_bytes(field << 3 | wire)


def const(n: int, b: bytes) -> Rows:
    """The same bytes `b` in each of n rows."""
    return Rows.of(np.broadcast_to(np.frombuffer(b, _U8), (n, len(b))))


def cat(*parts: Rows) -> Rows:
    """Rows joined left to right (all parts have the same N); nothing is copied until flat()."""
    return Rows(parts[0].n, sum((p.parts for p in parts), ()))


def _present(rows: Rows, present: np.ndarray) -> Rows:
    """`rows` where present [N] is True, no bytes where it is False."""
    return Rows(rows.n, tuple((d, np.broadcast_to(present[:, None], d.shape) if k is None else present[:, None] & k)
                           for d, k in rows.parts))


def varints(v: np.ndarray, present: np.ndarray | None = None) -> Rows:
    """[N] non-negative ints as varints (least significant group first); `present` False: no bytes."""
    v = np.asarray(v).astype(np.uint64)
    width = max(1, -(-int(v.max(initial=0)).bit_length() // 7))
    shifts = np.arange(width, dtype=np.uint64) * np.uint64(7)
    groups = v[:, None] >> shifts                                     # [N, width]
    more = np.zeros_like(groups, dtype=bool)
    more[:, :-1] = groups[:, 1:] != 0
    data = ((groups & np.uint64(0x7F)) | (more.astype(np.uint64) << np.uint64(7))).astype(_U8)
    keep = groups != 0
    keep[:, 0] = True
    if present is not None:
        keep &= present[:, None]
    return Rows.of(data, keep)


def uint(field: int, v: np.ndarray) -> Rows:
    """A singular varint field (uint32 / int64 / enum, values >= 0): absent where 0."""
    v = np.asarray(v)
    present = v != 0
    return cat(_present(const(len(v), tag(field, WIRE_VARINT)), present), varints(v, present))


def doubles(first_field: int, x: np.ndarray, *, optional: bool = False) -> Rows:
    """Singular double fields first_field, first_field + 1, ... from x [N, k] float64 (e.g. x, y, z):
    each absent where its bits are all zero, unless `optional` (proto3 `optional`, explicit presence:
    a set field is always written)."""
    x = np.ascontiguousarray(x, np.float64)
    n, k = x.shape
    if first_field + k - 1 > 15:
        raise ValueError("doubles: field numbers above 15 need a longer tag")
    data = np.empty((n, k, 9), _U8)
    data[:, :, 0] = [tag(first_field + i, WIRE_I64)[0] for i in range(k)]
    data[:, :, 1:] = x.view(_U8).reshape(n, k, 8)
    if optional:
        return Rows.of(data.reshape(n, 9 * k))
    present = x.view(np.uint64) != 0
    return Rows.of(data.reshape(n, 9 * k), np.repeat(present, 9, axis=1))


def packed_doubles(field: int, x: np.ndarray, count: np.ndarray | None = None) -> Rows:
    """A repeated double field from x [N, k] float64, packed; `count` [N]: only the first count[n]
    values of row n (default all k). Absent where a row has no values."""
    x = np.ascontiguousarray(x, np.float64)
    n, k = x.shape
    body = x.view(_U8).reshape(n, 8 * k)
    if count is None:
        if k == 0:
            return Rows(n)
        return cat(const(n, tag(field, WIRE_LEN) + varint_bytes(8 * k)), Rows.of(body))
    count = np.asarray(count, np.int64)
    present = count > 0
    return cat(_present(const(n, tag(field, WIRE_LEN)), present), varints(8 * count, present),
               Rows.of(body, np.arange(8 * k) < 8 * count[:, None]))


def string(n: int, field: int, s: str) -> Rows:
    """The same string field in n rows (absent if empty)."""
    b = s.encode()
    return const(n, tag(field, WIRE_LEN) + varint_bytes(len(b)) + b if b else b"")


def strings(field: int, choices: list[str], index: np.ndarray) -> Rows:
    """A string field whose value in row n is choices[index[n]] (e.g. the body name of each transform)."""
    enc = [tag(field, WIRE_LEN) + varint_bytes(len(b)) + b if b else b"" for b in (c.encode() for c in choices)]
    width = max(map(len, enc), default=0)
    table = np.zeros((len(enc), width), _U8)
    keep = np.zeros((len(enc), width), bool)
    for i, e in enumerate(enc):
        table[i, :len(e)] = np.frombuffer(e, _U8)
        keep[i, :len(e)] = True
    return Rows.of(table[index], keep[index])


def sub(field: int, body: Rows) -> Rows:
    """A set submessage field: tag, varint length, the body's bytes (written even when empty)."""
    return cat(const(body.n, tag(field, WIRE_LEN)), varints(body.lengths()), body)


def timestamp(field: int, ns: np.ndarray) -> Rows:
    """A google.protobuf.Timestamp field from ns [N] int64 >= 0 (seconds = 1, nanos = 2)."""
    sec, nanos = np.divmod(np.asarray(ns, np.int64), 1_000_000_000)
    return sub(field, cat(uint(1, sec), uint(2, nanos)))
