"""DYNAMIXEL Protocol 2.0 wire format, device side: CRC-16, framing, stuffing, status packets.

Written from the ROBOTIS e-manual (emanual.robotis.com/docs/en/dxl/protocol2/), sharing no code with the
host side, so that an encoding bug cannot hide by appearing on both ends of the wire.

Receiving (:class:`PacketParser`) follows what the Python dynamixel-sdk 4.1.0 actually sends:
the SDK never byte-stuffs its instruction packets, so a packet is framed by its LENGTH field,
the CRC is checked over the raw bytes as received, and only the stuffed form ``FF FF FD FD`` is
de-stuffed to ``FF FF FD`` (an unstuffed ``FF FF FD xx`` in a payload is accepted as data).

Sending: normal status packets are stuffed (LENGTH counts the inserted bytes, CRC covers them)
because real firmware does and the SDK de-stuffs them; fast (0x8A / 0x9A) replies are not
stuffed, because the SDK reads them raw.
"""

from __future__ import annotations

import struct
from array import array
from typing import NamedTuple

__all__ = [
    "CRC_TABLE", "crc16", "crc16_bytewise", "stuff", "destuff", "build_status", "build_fast_status",
    "build_status_fast",
    "build_status_u32",
    "build_instruction", "PacketParser", "Packet", "CorruptPacket",
    "HEADER", "BROADCAST_ID", "MAX_ID",
    "INST_PING", "INST_READ", "INST_WRITE", "INST_REG_WRITE", "INST_ACTION",
    "INST_FACTORY_RESET", "INST_REBOOT", "INST_CLEAR", "INST_BACKUP", "INST_STATUS",
    "INST_SYNC_READ", "INST_SYNC_WRITE", "INST_FAST_SYNC_READ", "INST_BULK_READ",
    "INST_BULK_WRITE", "INST_FAST_BULK_READ",
    "ERR_RESULT_FAIL", "ERR_INSTRUCTION", "ERR_CRC", "ERR_DATA_RANGE", "ERR_DATA_LENGTH",
    "ERR_DATA_LIMIT", "ERR_ACCESS", "ALERT_BIT", "MAX_LENGTH",
]

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
MAX_ID = 0xFC

INST_PING = 0x01
INST_READ = 0x02
INST_WRITE = 0x03
INST_REG_WRITE = 0x04
INST_ACTION = 0x05
INST_FACTORY_RESET = 0x06
INST_REBOOT = 0x08
INST_CLEAR = 0x10
INST_BACKUP = 0x20
INST_STATUS = 0x55
INST_SYNC_READ = 0x82
INST_SYNC_WRITE = 0x83
INST_FAST_SYNC_READ = 0x8A
INST_BULK_READ = 0x92
INST_BULK_WRITE = 0x93
INST_FAST_BULK_READ = 0x9A

ERR_RESULT_FAIL = 0x01
ERR_INSTRUCTION = 0x02
ERR_CRC = 0x03
ERR_DATA_RANGE = 0x04
ERR_DATA_LENGTH = 0x05
ERR_DATA_LIMIT = 0x06
ERR_ACCESS = 0x07
ALERT_BIT = 0x80

#: Largest LENGTH the device accepts (the SDK's own RXPACKET_MAX_LEN is 1024 as well).
MAX_LENGTH = 1024


def _make_table() -> tuple[int, ...]:
    table = []
    for i in range(256):
        c = i << 8
        for _ in range(8):
            c = ((c << 1) ^ 0x8005) if (c & 0x8000) else (c << 1)
        table.append(c & 0xFFFF)
    return tuple(table)


#: CRC-16/BUYPASS table (poly 0x8005, init 0, no reflection), generated, not copied.
CRC_TABLE = _make_table()


def crc16_bytewise(data, crc: int = 0) -> int:
    """CRC-16 (0x8005, init 0) of ``data`` (iterable of ints), continuing ``crc``: the
    textbook one-byte-at-a-time loop over :data:`CRC_TABLE`."""
    t = CRC_TABLE
    for b in data:
        crc = ((crc & 0xFF) << 8) ^ t[(crc >> 8) ^ b]
    return crc


def _make_word_table() -> list[int]:
    # Two bytes at once.  After feeding b1, b2 from state crc = (h << 8) | l the new state
    # depends only on (h ^ b1, l ^ b2).  Indexing by the little-endian word w = b1 | b2 << 8
    # and keeping the state byte-swapped (s = l << 8 | h) makes one step s' = W[s ^ w].
    t = CRC_TABLE
    w = [0] * 65536
    for x in range(65536):
        h, lo = x & 0xFF, x >> 8  # h ^ b1 in the low byte, lo ^ b2 in the high byte
        c1 = t[h]
        c2 = ((c1 & 0xFF) << 8) ^ t[lo ^ (c1 >> 8)]
        w[x] = ((c2 & 0xFF) << 8) | (c2 >> 8)
    return w


#: As a packed array (128 KiB, contiguous) rather than a list of 65536 int objects (~2.5 MB
#: scattered): inside a real SDK round trip the list's entries are mostly out of cache and a
#: lookup costs a cache miss or two; the array stays cache-resident.
_WORD_TABLE = array("H", _make_word_table())


def crc16(data, crc: int = 0) -> int:
    """CRC-16 (0x8005, init 0) of ``data`` (bytes-like or iterable of ints), continuing ``crc``.

    Processes two bytes per step with a 64 Ki-entry table derived from :data:`CRC_TABLE`;
    equal to :func:`crc16_bytewise` (a test checks it).
    """
    if data.__class__ is not bytes and data.__class__ is not bytearray:
        data = bytes(data)
    n = len(data)
    s = ((crc & 0xFF) << 8) | (crc >> 8)
    if n > 1:
        w = _WORD_TABLE
        half = n >> 1
        unpack = _UNPACKERS[half] if half < 64 else struct.Struct(f"<{half}H").unpack_from
        for word in unpack(data):
            s = w[s ^ word]
    crc = ((s & 0xFF) << 8) | (s >> 8)
    if n & 1:
        crc = ((crc & 0xFF) << 8) ^ CRC_TABLE[(crc >> 8) ^ data[n - 1]]
    return crc


_UNPACKERS = [struct.Struct(f"<{k}H").unpack_from for k in range(64)]


_PREFIX_INFO: dict = {}  # first 11 or 12 bytes of a packet -> (word-table state after them, packet length)


def _prefix_info(pre: bytes) -> tuple[int, int]:
    """``(state, n)`` for a packet that starts with ``pre``: the word-table CRC state after it and
    the total length its LENGTH field implies, or ``(0, -1)`` when the header, ID or LENGTH is not
    one the receiver accepts; memoised in _PREFIX_INFO."""
    length = pre[5] | (pre[6] << 8)
    if pre[:4] != HEADER or pre[4] not in _VALID_IDS or not 3 <= length <= MAX_LENGTH:
        info = (0, -1)
    else:
        c = crc16(pre)
        info = (((c & 0xFF) << 8) | (c >> 8), length + 7)
    if len(_PREFIX_INFO) >= 1024:
        _PREFIX_INFO.clear()
    _PREFIX_INFO[pre] = info
    return info


_tuple_new = tuple.__new__


_PAT = b"\xff\xff\xfd"
_PAT_STUFFED = b"\xff\xff\xfd\xfd"


def stuff(body: bytes) -> bytes:
    """Byte-stuff an instruction/parameter field: every ``FF FF FD`` gets an extra ``FD``."""
    return body.replace(_PAT, _PAT_STUFFED) if _PAT in body else body


def destuff(body: bytes) -> bytes:
    """Undo stuffing: ``FF FF FD FD`` -> ``FF FF FD``; an unstuffed ``FF FF FD xx`` stays."""
    return body.replace(_PAT_STUFFED, _PAT) if _PAT_STUFFED in body else body


def _frame(dev_id: int, body: bytes) -> bytes:
    length = len(body) + 2
    pkt = bytearray(HEADER)
    pkt += bytes((dev_id, length & 0xFF, length >> 8))
    pkt += body
    crc = crc16(pkt)
    pkt += bytes((crc & 0xFF, crc >> 8))
    return bytes(pkt)


def build_status(dev_id: int, error: int, params: bytes = b"") -> bytes:
    """A normal status packet ``FF FF FD 00 ID LEN 55 ERR params CRC``, stuffed."""
    return _frame(dev_id, stuff(bytes((INST_STATUS, error)) + bytes(params)))


_PREFIX_CACHE: dict = {}
_STATUS_CACHE: dict = {}  # memo: a status packet is a pure function of (id, error, params)


def build_status_fast(dev_id: int, error: int, params: bytes) -> bytes:
    """Same bytes as :func:`build_status`, with the header's CRC cached per (id, error, length)."""
    key = (dev_id, error, params)
    pkt = _STATUS_CACHE.get(key)
    if pkt is not None:
        return pkt
    if len(_STATUS_CACHE) >= 1024:
        _STATUS_CACHE.clear()
    if _PAT in params:
        pkt = _STATUS_CACHE[key] = build_status(dev_id, error, params)
        return pkt
    n = len(params)
    pkey = (dev_id, error, n)
    pc = _PREFIX_CACHE.get(pkey)
    if pc is None:
        length = n + 4
        prefix = HEADER + bytes((dev_id, length & 0xFF, length >> 8, INST_STATUS, error))
        pc = _PREFIX_CACHE[pkey] = (prefix, crc16(prefix))
    crc = crc16(params, pc[1]) if n else pc[1]
    pkt = _STATUS_CACHE[key] = pc[0] + params + bytes((crc & 0xFF, crc >> 8))
    return pkt


_U32_PREFIX: dict = {}


def build_status_u32(dev_id: int, error: int, value: int) -> bytes:
    """Status packet carrying one 4-byte little-endian value (e.g. Present Position): the
    same bytes as ``build_status(dev_id, error, value.to_bytes(4, "little", signed=...))``,
    computed with two word-table steps after a cached header CRC."""
    u = value & 0xFFFFFFFF
    if (u & 0xFFFFFF) == 0xFDFFFF or (u >> 8) == 0xFDFFFF:  # needs stuffing
        return build_status(dev_id, error, u.to_bytes(4, "little"))
    pc = _U32_PREFIX.get((dev_id, error))
    if pc is None:
        pc = u32_status_prefix(dev_id, error)
    w = _WORD_TABLE
    st = w[w[pc[3] ^ (u & 0xFFFF)] ^ (u >> 16)]
    return pc[2] + u.to_bytes(4, "little") + st.to_bytes(2, "big")


def u32_status_prefix(dev_id: int, error: int):
    """``(dev_id, error, prefix, state)`` for a 4-byte-parameter status packet: the 9 header
    bytes and the word-table CRC state after them (byte-swapped domain).  The packet for an
    unsigned 32-bit value ``u`` (not needing stuffing) is ``prefix + u (LE) + st (BE)`` with
    ``st = W[W[state ^ (u & 0xFFFF)] ^ (u >> 16)]``."""
    prefix = HEADER + bytes((dev_id, 8, 0, INST_STATUS, error))
    c = crc16(prefix)
    pc = _U32_PREFIX[(dev_id, error)] = (dev_id, error, prefix, ((c & 0xFF) << 8) | (c >> 8))
    return pc


def build_fast_status(entries) -> bytes:
    """One fast-read reply (0x8A/0x9A) from ID 0xFE: per device ``ERR ID DATA CRC``.

    ``entries`` is a sequence of ``(error, id, data)``.  Each device's CRC is the running CRC
    of the packet so far (so the last one is the packet CRC).  Not stuffed.
    """
    length = 1 + sum(len(d) + 4 for _, _, d in entries)
    pkt = bytearray(HEADER)
    pkt += bytes((BROADCAST_ID, length & 0xFF, length >> 8, INST_STATUS))
    crc = crc16(pkt)
    for err, dev_id, data in entries:
        block = bytes((err, dev_id)) + bytes(data)
        pkt += block
        crc = crc16(block, crc)
        crc_bytes = bytes((crc & 0xFF, crc >> 8))
        pkt += crc_bytes
        crc = crc16(crc_bytes, crc)
    return bytes(pkt)


def build_instruction(dev_id: int, instruction: int, params: bytes = b"", *, stuffed: bool = True) -> bytes:
    """An instruction packet as a host sends it (for tests).  ``stuffed=False`` mimics the SDK."""
    body = bytes((instruction,)) + bytes(params)
    if stuffed:
        body = stuff(body)
    return _frame(dev_id, body)


class Packet(NamedTuple):
    """A received instruction packet with a valid CRC; ``params`` already de-stuffed."""

    id: int
    instruction: int
    params: bytes
    raw_len: int


class CorruptPacket(NamedTuple):
    """A framed packet whose CRC did not match (never acted upon)."""

    id: int
    instruction: int
    raw_len: int


def _accept(seen: dict, data: bytes, n: int, m: int) -> list:
    """The fast path's result for one whole, CRC-checked packet ``data`` (``n`` bytes, CRC at ``m``):
    [] for a status packet, else the Packet with its parameters unstuffed; memoised in ``seen``."""
    inst = data[7]
    if inst == INST_STATUS:
        res: list = []
    else:
        prm = data[8:m]
        if _PAT_STUFFED in prm:
            prm = prm.replace(_PAT_STUFFED, _PAT)
        res = [_tuple_new(Packet, (data[4], inst, prm, n))]
    if len(seen) >= 512:
        seen.clear()
    seen[data] = res
    return res


class PacketParser:
    """Device-side receiver: frames packets by LENGTH from an arbitrary byte stream.

    * Garbage before a header is skipped; a header candidate is ``FF FF FD`` followed by the
      reserved byte 0x00 (``FF FF FD FD`` is stuffed data, not a header).
    * IDs 0xFD/0xFF, LENGTH < 3 or > :data:`MAX_LENGTH`: the candidate is dropped (one byte) and
      the search goes on.
    * A frame with a bad CRC is reported as :class:`CorruptPacket` and only its first byte is
      dropped, so a valid packet that follows a truncated one is still found.
    * A partial packet older than ``stale_s`` (by the ``now`` values passed to :meth:`feed`) is
      discarded when new bytes arrive: the inter-byte timeout of real firmware.
    """

    def __init__(self, stale_s: float = 0.05) -> None:
        self.buf = bytearray()
        self.stale_s = stale_s
        self._last_rx = 0.0
        self._seen: dict[bytes, list] = {}

    def reset(self) -> None:
        """Drop any partial packet."""
        self.buf.clear()

    def feed(self, data: bytes, now: float = 0.0) -> list:
        """Append bytes; return the list of complete :class:`Packet` / :class:`CorruptPacket`."""
        buf = self.buf
        if buf and now - self._last_rx > self.stale_s:
            buf.clear()
        self._last_rx = now
        if not buf:
            # fast path: exactly one well-formed packet (validated ones are memoised: a packet's
            # validity and content are a pure function of its bytes)
            if data.__class__ is not bytes:
                data = bytes(data)
            seen = self._seen
            hit = seen.get(data)
            if hit is not None:
                return hit
            n = len(data)
            m = n - 2
            if m >= 16:
                # CRC check in place, in the word table's byte-swapped state domain (compared
                # with the stored CRC at the end): the state after the first 11 or 12 bytes
                # (header .. Sync data length, the same every cycle of a stream; an odd count
                # when the rest is odd, so the rest is whole words) and the header checks
                # memoised together in _PREFIX_INFO
                pn = 12 - (m & 1)
                pre = data[:pn]
                info = _PREFIX_INFO.get(pre)
                if info is None:
                    info = _prefix_info(pre)
                if info[1] == n:
                    st = info[0]
                    w = _WORD_TABLE
                    half = (m - pn) >> 1
                    for word in (_UNPACKERS[half] if half < 64
                                 else struct.Struct(f"<{half}H").unpack_from)(data, pn):
                        st = w[st ^ word]
                    if st == (data[m] << 8) | data[m + 1]:
                        return _accept(seen, data, n, m)
            elif n >= 10 and data[:4] == HEADER:
                length = data[5] | (data[6] << 8)
                if length + 7 == n and data[4] in _VALID_IDS:  # (n < 18: LENGTH 3..10)
                    w = _WORD_TABLE
                    st = 0
                    for word in _UNPACKERS[m >> 1](data):
                        st = w[st ^ word]
                    if m & 1:
                        crc = ((st & 0xFF) << 8) | (st >> 8)
                        ok = (((crc & 0xFF) << 8) ^ CRC_TABLE[(crc >> 8) ^ data[m - 1]]) \
                            == data[m] | (data[m + 1] << 8)
                    else:
                        ok = st == (data[m] << 8) | data[m + 1]
                    if ok:
                        return _accept(seen, data, n, m)
        buf += data
        out: list = []
        while True:
            n = len(buf)
            if n < 4:
                break
            idx = buf.find(_PAT)
            if idx < 0:
                # keep a possible partial header at the end
                keep = 2 if buf.endswith(b"\xff\xff") else (1 if buf.endswith(b"\xff") else 0)
                del buf[: n - keep]
                break
            if idx:
                del buf[:idx]
                n = len(buf)
            if n < 7:
                break
            if buf[3] != 0x00 or buf[4] not in _VALID_IDS:
                del buf[0]
                continue
            length = buf[5] | (buf[6] << 8)
            if length < 3 or length > MAX_LENGTH:
                del buf[0]
                continue
            total = length + 7
            if n < total:
                break
            crc = buf[total - 2] | (buf[total - 1] << 8)
            if crc16(buf[: total - 2]) != crc:
                out.append(CorruptPacket(buf[4], buf[7], total))
                del buf[0]
                continue
            inst = buf[7]
            if inst != INST_STATUS:
                out.append(Packet(buf[4], inst, destuff(bytes(buf[8 : total - 2])), total))
            del buf[:total]
        return out


_VALID_IDS = frozenset(list(range(0, MAX_ID + 1)) + [BROADCAST_ID])
