"""Read every intact chunk of an MCAP file, also one that is damaged or cut short.

The `mcap` library's readers, `rosbags` and Foxglove stop at the first record that does
not read back (a CRC mismatch, a length past the end): everything after it is lost,
though the chunks after a damaged one are usually intact. `read_mcap()` reads a file
chunk by chunk instead:

- With an intact summary (its CRC checked), through the summary's chunk index: every
  chunk is read from its offset and checked against its CRC on its own, and a chunk that
  does not read back is left out, described by its index entry (log times) and its
  message index records (how many messages of which channel it held).
- Without one (a recording killed before it closed, or a damaged summary), front to back,
  record by record (opcode, 8-byte length, body; MCAP specification, "Records"). At a
  record that does not read back, or whose length points past the end of the file, the
  scan looks forward for the next record that does: a Chunk whose CRC matches (or, for
  a chunk written without CRC, that decompresses to exactly its stated size and whose
  records read back), a Schema or Channel whose fields fill exactly its length, or the
  DataEnd that closes the data section. So damage costs the chunk it hits and nothing
  after it.

Schema and Channel records come from the summary when it is intact, else from the data
section (inside chunks and, as `bag.Rosbag2Writer` also writes them, outside), so the
channels of a topic without messages are found too. Pure: the `mcap` library and the
standard library.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import io
import mmap
import os
import struct
from typing import Dict, List, Optional, Tuple, Union
import zlib

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, ChunkIndex, Message, MessageIndex, Schema
from mcap.stream_reader import breakup_chunk, StreamReader

__all__ = ['MAGIC', 'McapContents', 'read_mcap', 'Skipped']

MAGIC = b'\x89MCAP0\r\n'
_FOOTER_SIZE = 1 + 8 + 8 + 8 + 4  # opcode, length, summary start, offsets start, CRC
_RECORD_HEAD = 9  # opcode, length
_CHUNK_FIXED = 8 + 8 + 8 + 4 + 4 + 8  # times, sizes, CRC, compression and records lengths
_COMPRESSIONS = (b'', b'lz4', b'zstd')

# What mcap and struct raise on bytes that do not read back as the record they claim.
_UNREADABLE = (McapError, EOFError, struct.error, ValueError, RuntimeError, OverflowError,
               MemoryError, KeyError, IndexError, TypeError, UnicodeDecodeError)

PathLike = Union[str, 'os.PathLike[str]']


@dataclass
class Skipped:
    """Bytes of the file that were left out: a damaged chunk, a cut, unreadable bytes."""

    offset: int
    """Byte offset in the file where they start."""
    length: int
    """How many bytes were left out."""
    reason: str
    """Why: 'CRC mismatch', 'cut short', 'unreadable', ..."""
    start_ns: Optional[int] = None
    """Log time of the first message they held, when the summary's index says so (ns)."""
    end_ns: Optional[int] = None
    """Log time of the last message they held, when the summary's index says so (ns)."""
    messages: Dict[int, int] = field(default_factory=dict)
    """Messages they held per channel id, from their message index records when intact."""
    messages_before: Optional[int] = None
    """Without the index: how many intact messages the file holds before them."""


@dataclass
class McapContents:
    """What `read_mcap` found in one file."""

    size: int
    schemas: Dict[int, Schema] = field(default_factory=dict)
    channels: Dict[int, Channel] = field(default_factory=dict)
    messages: List[Message] = field(default_factory=list)
    """Every intact message, in file order."""
    skipped: List[Skipped] = field(default_factory=list)
    """What was left out, in file order."""
    summary: bool = False
    """Whether the file had an intact summary (and was read through its chunk index)."""

    @property
    def complete(self) -> bool:
        """An intact summary and nothing left out."""
        return self.summary and not self.skipped


def _u64(data, at: int) -> int:
    return struct.unpack_from('<Q', data, at)[0]


_Summary = Tuple[Dict[int, Schema], Dict[int, Channel], List[ChunkIndex]]


def _summary(data, size: int) -> Optional[_Summary]:
    """Schemas, channels and chunk indexes of an intact summary; None without one."""
    footer = size - len(MAGIC) - _FOOTER_SIZE
    if footer < len(MAGIC) or data[size - len(MAGIC):size] != MAGIC:
        return None
    if data[footer] != Opcode.FOOTER or _u64(data, footer + 1) != _FOOTER_SIZE - _RECORD_HEAD:
        return None
    start, _, crc = struct.unpack_from('<QQI', data, footer + _RECORD_HEAD)
    if not len(MAGIC) <= start <= footer:
        return None
    if crc and zlib.crc32(data[start:footer + _FOOTER_SIZE - 4]) != crc:
        return None
    schemas: Dict[int, Schema] = {}
    channels: Dict[int, Channel] = {}
    indexes: List[ChunkIndex] = []
    try:
        for record in StreamReader(io.BytesIO(data[start:size]), skip_magic=True).records:
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, ChunkIndex):
                indexes.append(record)
    except _UNREADABLE:
        return None
    return schemas, channels, indexes


def _chunk_at(data, at: int, end: int, length: Optional[int] = None) -> List[object]:
    """The records of the Chunk record at `at` (ending by `end`); raises if it is damaged.

    :param length: the record's length as the chunk index says; else its length field.
    """
    if data[at] != Opcode.CHUNK:
        raise ValueError('not a chunk record')
    length = _u64(data, at + 1) if length is None else length
    if at + _RECORD_HEAD + length > end:
        raise EOFError('cut short')
    body = data[at + _RECORD_HEAD:at + _RECORD_HEAD + length]
    chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
    if _CHUNK_FIXED + len(chunk.compression) + len(chunk.data) != length:
        raise ValueError('chunk fields do not fill its length')
    if chunk.uncompressed_crc == 0 and chunk.compression == '' and \
            chunk.uncompressed_size != len(chunk.data):
        raise ValueError('chunk size does not match')
    records = breakup_chunk(chunk, validate_crc=True)
    if chunk.uncompressed_crc == 0 and chunk.data and not records:
        raise ValueError('no record in the chunk')
    return records


def _reason(error: BaseException) -> str:
    if 'crc' in type(error).__name__.lower() or 'crc' in str(error).lower():
        return 'CRC mismatch'
    if isinstance(error, EOFError) or 'cut short' in str(error):
        return 'cut short'
    return 'unreadable'


def _index_counts(data, size: int, index: ChunkIndex) -> Dict[int, int]:
    """Messages per channel of a chunk, from its message index records (those intact)."""
    counts: Dict[int, int] = {}
    for channel_id, offset in index.message_index_offsets.items():
        try:
            if data[offset] != Opcode.MESSAGE_INDEX:
                continue
            length = _u64(data, offset + 1)
            if offset + _RECORD_HEAD + length > size:
                continue
            stream = ReadDataStream(io.BytesIO(
                data[offset + _RECORD_HEAD:offset + _RECORD_HEAD + length]))
            counts[channel_id] = len(MessageIndex.read(stream).records)
        except _UNREADABLE:
            continue
    return counts


def _take(contents: McapContents, records) -> None:
    for record in records:
        if isinstance(record, Message):
            contents.messages.append(record)
        elif isinstance(record, Schema):
            contents.schemas.setdefault(record.id, record)
        elif isinstance(record, Channel):
            contents.channels.setdefault(record.id, record)


def _read_indexed(data, contents: McapContents, indexes: List[ChunkIndex]) -> None:
    for index in sorted(indexes, key=lambda i: i.chunk_start_offset):
        at = index.chunk_start_offset
        try:
            records = _chunk_at(data, at, contents.size, index.chunk_length - _RECORD_HEAD)
        except _UNREADABLE as e:
            contents.skipped.append(Skipped(
                at, index.chunk_length, _reason(e), index.message_start_time,
                index.message_end_time, _index_counts(data, contents.size, index)))
            continue
        _take(contents, records)


def _exact(read, body: bytes) -> bool:
    """Whether `body` reads back as one record of this kind that fills it exactly."""
    stream = ReadDataStream(io.BytesIO(body))
    try:
        read(stream)
    except _UNREADABLE:
        return False
    return stream.count == len(body)


def _readable_at(data, at: int, end: int) -> bool:
    """Whether a record the scan can trust starts at `at`."""
    opcode = data[at]
    if at + _RECORD_HEAD > end:
        return False
    length = _u64(data, at + 1)
    if at + _RECORD_HEAD + length > end:
        return False
    if opcode == Opcode.DATA_END:
        return length == 4
    if opcode == Opcode.CHUNK:
        if length < _CHUNK_FIXED:
            return False
        compression_length = struct.unpack_from('<I', data, at + _RECORD_HEAD + 28)[0]
        if compression_length > 4:
            return False
        name_at = at + _RECORD_HEAD + 32
        if bytes(data[name_at:name_at + compression_length]) not in _COMPRESSIONS:
            return False
        try:
            _chunk_at(data, at, end)
        except _UNREADABLE:
            return False
        return True
    kinds = {Opcode.SCHEMA: Schema.read, Opcode.CHANNEL: Channel.read}
    if opcode in kinds:
        return _exact(kinds[opcode], data[at + _RECORD_HEAD:at + _RECORD_HEAD + length])
    return False


def _resync(data, start: int, end: int) -> int:
    """Offset of the next record the scan can trust at or after `start`; `end` if none."""
    kinds = (Opcode.CHUNK, Opcode.SCHEMA, Opcode.CHANNEL, Opcode.DATA_END)
    following = {op: data.find(bytes([op]), start, end) for op in kinds}
    while True:
        found = [p for p in following.values() if p >= 0]
        if not found:
            return end
        at = min(found)
        if _readable_at(data, at, end):
            return at
        for op, p in following.items():
            if p == at:
                following[op] = data.find(bytes([op]), at + 1, end)


def _index_records_after(data, at: int, end: int) -> Dict[int, int]:
    """Messages per channel from the message index records that follow a chunk at `at`."""
    counts: Dict[int, int] = {}
    while at + _RECORD_HEAD <= end and data[at] == Opcode.MESSAGE_INDEX:
        length = _u64(data, at + 1)
        if at + _RECORD_HEAD + length > end:
            break
        stream = ReadDataStream(io.BytesIO(data[at + _RECORD_HEAD:at + _RECORD_HEAD + length]))
        try:
            index = MessageIndex.read(stream)
        except _UNREADABLE:
            break
        counts[index.channel_id] = counts.get(index.channel_id, 0) + len(index.records)
        at += _RECORD_HEAD + length
    return counts


def _scan(data, contents: McapContents) -> None:
    """Front to back; past a record that does not read back, on to the next that does."""
    end = contents.size
    at = len(MAGIC)
    while at + _RECORD_HEAD <= end:
        opcode = data[at]
        length = _u64(data, at + 1)
        record_end = at + _RECORD_HEAD + length
        if opcode in (Opcode.DATA_END, Opcode.FOOTER) and record_end <= end:
            return  # the summary follows; the data section is read
        try:
            if record_end > end:
                raise EOFError('cut short')
            body = data[at + _RECORD_HEAD:record_end]
            if opcode == Opcode.CHUNK:
                _take(contents, _chunk_at(data, at, end))
            elif opcode == Opcode.MESSAGE:
                _take(contents, [Message.read(ReadDataStream(io.BytesIO(body)), length)])
            elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
                kind = Schema if opcode == Opcode.SCHEMA else Channel
                if not _exact(kind.read, body):
                    raise ValueError(f'{kind.__name__} fields do not fill its length')
                _take(contents, [kind.read(ReadDataStream(io.BytesIO(body)))])
            elif opcode == Opcode.HEADER and at != len(MAGIC) or opcode == 0 or \
                    Opcode.DATA_END < opcode < 0x80:  # 0x80-0xff: private records
                raise ValueError(f'no record with opcode {opcode:#x} here')
            at = record_end  # message indexes, metadata, attachments: nothing to read
        except _UNREADABLE as e:
            following = _resync(data, at + 1, end)
            reason = _reason(e) if record_end <= end or following == end else 'unreadable'
            counts = (_index_records_after(data, record_end, end)
                      if opcode == Opcode.CHUNK and record_end <= end else {})
            contents.skipped.append(Skipped(at, following - at, reason, messages=counts,
                                            messages_before=len(contents.messages)))
            at = following
    if at < end:
        contents.skipped.append(Skipped(at, end - at, 'cut short',
                                        messages_before=len(contents.messages)))


def read_mcap(path: PathLike) -> McapContents:
    """Read every intact record of one MCAP file; see the module's description.

    :raises ValueError: the file does not begin with the MCAP magic.
    :raises OSError: it cannot be read.
    """
    with open(path, 'rb') as f:
        size = os.fstat(f.fileno()).st_size
        if size < len(MAGIC) or f.read(len(MAGIC)) != MAGIC:
            raise ValueError('it does not begin with the MCAP magic')
        data = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
    contents = McapContents(size)
    try:
        summary = _summary(data, size)
        if summary is not None and summary[2]:
            contents.schemas, contents.channels, indexes = summary
            contents.summary = True
            _read_indexed(data, contents, indexes)
        else:
            _scan(data, contents)
            if summary is not None:  # intact, without chunks: its channels are the truth
                contents.summary = True
                contents.schemas.update(summary[0])
                contents.channels.update(summary[1])
    finally:
        data.close()
    return contents
