"""The bag reader: walks an MCAP file record by record and recovers everything before a cut."""

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from io import BytesIO
import os
from pathlib import Path
import struct
from typing import Any, Optional

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.stream_reader import breakup_chunk

from delta_bringup.bag_errors import BagError, BagNotFoundError, NotMcapError
from delta_bringup.bag_format import MCAP_MAGIC, size_text


@dataclass(frozen=True)
class BagMessage:
    """One message of a bag: its topic and type, times (ns), MCAP sequence and CDR bytes."""

    topic: str
    type_name: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes
    channel_id: int


@dataclass
class ReadReport:
    """What reading a file found: its structure, and for a cut file what was lost."""

    path: Path
    size: int
    profile: str = ''
    library: str = ''
    complete: bool = False          # footer and closing magic found
    data_end: bool = False          # the data section was closed (recorder finished)
    end_offset: int = 8             # where the last complete record ends
    chunks: int = 0                 # complete chunks read
    corrupt_chunks: list[str] = field(default_factory=list)
    truncation: str = ''            # what the cut destroyed, in words; '' if none
    lost_chunk: Optional[dict[str, int]] = None   # the cut chunk's header, if readable
    orphan_messages: int = 0        # messages whose channel record was lost
    messages: int = 0
    channel_counts: dict[int, int] = field(default_factory=dict)   # messages per channel
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    statistics: Optional[Statistics] = None
    chunk_indexes: list[ChunkIndex] = field(default_factory=list)

    @property
    def truncated(self) -> bool:
        """Whether the file lacks its footer (a recorder that did not finish)."""
        return not self.complete


_RECORD_TYPES: dict[int, Any] = {
    Opcode.HEADER: Header, Opcode.FOOTER: Footer, Opcode.SCHEMA: Schema,
    Opcode.CHANNEL: Channel, Opcode.CHUNK: Chunk, Opcode.MESSAGE_INDEX: MessageIndex,
    Opcode.CHUNK_INDEX: ChunkIndex, Opcode.ATTACHMENT: Attachment,
    Opcode.ATTACHMENT_INDEX: AttachmentIndex, Opcode.STATISTICS: Statistics,
    Opcode.METADATA: Metadata, Opcode.METADATA_INDEX: MetadataIndex,
    Opcode.SUMMARY_OFFSET: SummaryOffset, Opcode.DATA_END: DataEnd,
}
# A chunk record starts with start time, end time, uncompressed size (u64 each), CRC (u32).
_CHUNK_HEAD = struct.Struct('<QQQI')


def _opcode_name(opcode: int) -> str:
    try:
        return Opcode(opcode).name
    except ValueError:
        return f'opcode 0x{opcode:02x}'


def _parse_record(opcode: int, body: bytes) -> Optional[McapRecord]:
    """Parse one complete record body with mcap's record classes (None: unknown opcode)."""
    if opcode == Opcode.MESSAGE:
        return Message.read(ReadDataStream(BytesIO(body)), len(body))
    cls = _RECORD_TYPES.get(opcode)
    return cls.read(ReadDataStream(BytesIO(body))) if cls is not None else None


class BagReader:
    """Reads an MCAP file record by record, recovering everything before a cut.

    The summary section is not needed: messages come from the data section in file order
    (our recorder writes them in receive order), chunk CRCs are checked, and a file that
    ends inside a record (a recorder killed with SIGKILL) yields every complete chunk and
    says in `report` what the cut destroyed.
    """

    def __init__(self, path: 'os.PathLike[str] | str') -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise BagNotFoundError(f'{self.path}: no such file')
        if not self.path.is_file():
            raise BagNotFoundError(f'{self.path} is not a file')
        try:
            with open(self.path, 'rb') as fh:
                magic = fh.read(len(MCAP_MAGIC))
        except OSError as exc:
            raise BagError(f'cannot read {self.path}: {exc.strerror}') from None
        if not magic:
            raise NotMcapError(f'{self.path} is empty, not an MCAP file')
        if magic != MCAP_MAGIC[:len(magic)] or len(magic) < len(MCAP_MAGIC):
            if magic == MCAP_MAGIC[:len(magic)]:
                raise NotMcapError(f'{self.path} ends inside the MCAP magic ({len(magic)} B): '
                                   'nothing was recorded')
            raise NotMcapError(f'{self.path} is not an MCAP file (it does not start with the '
                               f'MCAP magic bytes; first bytes {magic[:8]!r})')
        self.report = ReadReport(self.path, self.path.stat().st_size)

    def messages(self, topics: Optional[Iterable[str]] = None) -> Iterator[BagMessage]:
        """Yield the messages (of the given topics, or all) in file order; fill `report`."""
        wanted = set(topics) if topics is not None else None
        for record in self._records():
            if isinstance(record, Message):
                channel = self.report.channels.get(record.channel_id)
                if channel is None:
                    self.report.orphan_messages += 1
                    continue
                self.report.messages += 1
                counts = self.report.channel_counts
                counts[record.channel_id] = counts.get(record.channel_id, 0) + 1
                if wanted is not None and channel.topic not in wanted:
                    continue
                schema = self.report.schemas.get(channel.schema_id)
                yield BagMessage(channel.topic, schema.name if schema else '',
                                 record.log_time, record.publish_time, record.sequence,
                                 record.data, record.channel_id)

    def scan(self) -> ReadReport:
        """Read the whole file (every message) and return the report."""
        for _ in self.messages():
            pass
        return self.report

    def _records(self) -> Iterator[McapRecord]:
        rep = ReadReport(self.path, self.path.stat().st_size)
        self.report = rep
        with open(self.path, 'rb') as fh:
            fh.seek(len(MCAP_MAGIC))
            offset = len(MCAP_MAGIC)
            while True:
                head = fh.read(9)
                if len(head) < 9:
                    if head:
                        rep.truncation = (f'the file ends {len(head)} B into the header of a '
                                          f'record at byte {offset}')
                    else:
                        rep.truncation = f'the file ends after a complete record at byte {offset}'
                    break
                opcode, length = struct.unpack('<BQ', head)
                available = rep.size - offset - 9
                if length > available:
                    self._note_cut(fh, opcode, length, available, offset)
                    break
                body = fh.read(length)
                try:
                    record = _parse_record(opcode, body)
                except (McapError, struct.error, UnicodeDecodeError, ValueError) as exc:
                    rep.truncation = (f'unreadable {_opcode_name(opcode)} record at byte '
                                      f'{offset}: {exc}')
                    break
                offset += 9 + length
                rep.end_offset = offset
                if isinstance(record, Chunk):
                    try:
                        inner = breakup_chunk(record, validate_crc=True)
                    except Exception as exc:  # noqa: BLE001 - zstd/lz4/CRC errors vary
                        rep.corrupt_chunks.append(f'chunk at byte {offset - 9 - length} '
                                                  f'({size_text(length)}): {exc}')
                        continue
                    rep.chunks += 1
                    for item in inner:
                        self._note(item)
                        yield item
                    continue
                if record is None:
                    continue
                self._note(record)
                if isinstance(record, Footer):
                    magic = fh.read(len(MCAP_MAGIC))
                    if magic == MCAP_MAGIC:
                        rep.complete = True
                    else:
                        rep.truncation = 'the closing magic after the footer is missing'
                    break
                yield record

    def _note(self, record: McapRecord) -> None:
        rep = self.report
        if isinstance(record, Header):
            rep.profile, rep.library = record.profile, record.library
        elif isinstance(record, Schema):
            rep.schemas.setdefault(record.id, record)
        elif isinstance(record, Channel):
            rep.channels.setdefault(record.id, record)
        elif isinstance(record, Metadata):
            rep.metadata[record.name] = dict(record.metadata)
        elif isinstance(record, DataEnd):
            rep.data_end = True
        elif isinstance(record, Statistics):
            rep.statistics = record
        elif isinstance(record, ChunkIndex):
            rep.chunk_indexes.append(record)

    def _note_cut(self, fh: Any, opcode: int, length: int, available: int, offset: int) -> None:
        rep = self.report
        name = _opcode_name(opcode)
        rep.truncation = (f'the file ends inside a {name} record at byte {offset} '
                          f'({size_text(max(0, available))} of {size_text(length)} present)')
        if opcode == Opcode.CHUNK and available >= _CHUNK_HEAD.size:
            start, end, size, _ = _CHUNK_HEAD.unpack(fh.read(_CHUNK_HEAD.size))
            rep.lost_chunk = {'message_start_time': start, 'message_end_time': end,
                              'uncompressed_size': size}


def read_messages(path: 'os.PathLike[str] | str',
                  topics: Optional[Iterable[str]] = None) -> Iterator[BagMessage]:
    """Yield the messages of a bag in file order (see BagReader)."""
    return BagReader(path).messages(topics)
