"""The bag writer: one MCAP file as rosbag2's MCAP storage writes it, crash and full-disk safe.

Crash safety: every finished chunk goes straight to the kernel (no user-space buffer), so
a recorder killed with SIGKILL leaves a file whose complete chunks can all be read back.
Full disk: the writer stops before the file could run out of room for its own ending
(see `BagWriter`).
"""

from collections.abc import Callable
from dataclasses import dataclass, replace
import errno
import os
from pathlib import Path
import resource
import time
from typing import Any, Optional

from mcap.data_stream import RecordBuilder
from mcap.records import Channel, DataEnd, Footer, McapRecord, Metadata, Schema, Statistics
from mcap.writer import CompressionType, LIBRARY_IDENTIFIER, Writer

from delta_bringup.bag_errors import BagError, BagExistsError, BagWriteError, DiskFullError
from delta_bringup.bag_format import (
    MCAP_MAGIC,
    message_definition,
    MESSAGE_ENCODING,
    normalize_type_name,
    PROFILE,
    SCHEMA_ENCODING,
    size_text,
)

#: Default chunk size, bytes (uncompressed). At the loop's ~1 MB/s that is ~0.13 s of data:
#: what a recorder killed with SIGKILL can lose at most.
DEFAULT_CHUNK_SIZE = 128 * 1024
CHUNK_SIZE_RANGE = (1024, 64 * 1024 * 1024)
COMPRESSIONS = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                'none': CompressionType.NONE}

#: Bytes kept free beyond the computed size of the file's ending: the metadata records a
#: recorder writes at its end, and the filesystem's block rounding and bookkeeping.
DEFAULT_TAIL_RESERVE = 64 * 1024
#: Bytes of a Message record besides its data (opcode, length, channel id, sequence, times).
_MESSAGE_OVERHEAD = 1 + 8 + 2 + 4 + 8 + 8


def _record_size(record: McapRecord) -> int:
    """Return the bytes a record takes in the file, opcode and length included."""
    builder = RecordBuilder()
    record.write(builder)
    return builder.count


def compressed_bound(n: int) -> int:
    """Return an upper bound on the size of n bytes after zstd, lz4 (frame) or no compression.

    zstd.h's ZSTD_COMPRESSBOUND is n + n/256 plus at most 64 B below 128 KiB, with a frame
    header of at most 18 B; lz4frame.h's LZ4F_compressBound adds n/255 and a few bytes per
    64 KiB block and frame: n/64 + 1 KiB covers both with room to spare.
    """
    return n + n // 64 + 1024


class _KernelFile:
    """A write-only file that hands every write to the kernel at once (no user buffer).

    A process killed with SIGKILL then loses nothing it has written: the MCAP writer
    writes once per finished chunk, so this costs a few system calls per chunk.
    `position` counts the bytes the kernel took, also those of a write that failed half
    way (a file-size limit or a full disk takes what fits, then refuses).
    """

    def __init__(self, fd: int) -> None:
        self._fd = fd
        self.position = 0

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
            self.position += n
        return len(data)

    def tell(self) -> int:
        return self.position

    def truncate(self, size: int) -> None:
        """Cut the file back to size bytes and write on from there."""
        os.ftruncate(self._fd, size)
        os.lseek(self._fd, size, os.SEEK_SET)
        self.position = size

    def room(self) -> tuple[int, str]:
        """Return the offset the file can grow to now, and what sets it, in words.

        The smaller of the file-size limit (RLIMIT_FSIZE: a write past it fails with
        EFBIG, or SIGXFSZ kills the process if that signal is not ignored) and the current
        size plus the space free to this user on the filesystem (ENOSPC past it).
        """
        st = os.fstatvfs(self._fd)
        free = st.f_bavail * st.f_frsize
        limits = [(self.position + free, f'the filesystem has {size_text(free)} free')]
        soft, _ = resource.getrlimit(resource.RLIMIT_FSIZE)
        if soft != resource.RLIM_INFINITY:
            limits.append((soft, f'the file-size limit (RLIMIT_FSIZE) is {soft} B'))
        return min(limits)

    def flush(self) -> None:
        """Nothing to do: every write already went to the kernel."""

    def fsync(self) -> None:
        os.fsync(self._fd)

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


@dataclass
class TopicCount:
    """What a writer wrote on one channel."""

    topic: str
    type_name: str
    count: int = 0
    bytes: int = 0
    first_log_ns: int = 0
    last_log_ns: int = 0


class BagWriter:
    """Writes one MCAP file as rosbag2's MCAP storage does, chunked and crash-tolerant.

    Never replaces an existing file unless overwrite is true (the file is created with
    O_EXCL). Every finished chunk is in the kernel at once; `flush_if_older` closes the open
    chunk when it has been open longer than a given time, so that slow topics are not held
    in memory for long either.

    A full disk or a file-size limit never leaves a file without its ending. The room is
    reserved, not preallocated: before taking a message the writer checks that the file
    can still grow by everything it would have to write if it stopped right after it (the
    open chunk with the message, compressed, bounded by `compressed_bound`, and its
    message indexes; then the data end, the summary repeating every schema and channel,
    the statistics, one chunk index per chunk, metadata indexes, summary offsets, footer
    and magic; plus `tail_reserve` bytes for the metadata written at the end and the
    filesystem's rounding). The room is the smaller of RLIMIT_FSIZE and the free space
    (`_KernelFile.room`), looked up again after every chunk. When it is short, the
    message is refused with DiskFullError before anything is written, no later message is
    taken, and `close` ends the file with mcap's own summary in the room kept for it:
    every message taken before the stop is in the file. (Preallocated space would not
    do: an MCAP file ends with its footer, so the file's size must be its content.)

    If the system refuses a write all the same (another process filled the disk between
    two looks, an I/O error), the writer cuts the file back to where the failing step
    began, so no half-written record stays, takes no more messages (BagWriteError), and
    `close` ends the file in one write of its own: the metadata, a data end, a summary of
    schemas, channels and statistics (no chunk indexes: readers read the data section),
    the footer and the magic. Lost then: the messages of the chunk whose write failed;
    `topics` and `message_count` go back to the chunks in the file. If even that ending
    does not fit, the file is cut back to its last complete chunk again, which
    `BagReader` reads as a file whose recorder was stopped.
    """

    def __init__(self, path: 'os.PathLike[str] | str', *, chunk_size: int = DEFAULT_CHUNK_SIZE,
                 compression: str = 'zstd', overwrite: bool = False,
                 library: str = 'delta_bringup.bagfile',
                 tail_reserve: int = DEFAULT_TAIL_RESERVE) -> None:
        if compression not in COMPRESSIONS:
            raise BagError(f"unknown compression '{compression}' (one of: "
                           f"{', '.join(COMPRESSIONS)})")
        if not CHUNK_SIZE_RANGE[0] <= chunk_size <= CHUNK_SIZE_RANGE[1]:
            raise BagError(f'chunk size {chunk_size} B outside {list(CHUNK_SIZE_RANGE)} B')
        if tail_reserve < 0:
            raise BagError(f'tail reserve {tail_reserve} B must not be negative')
        self.path = Path(path)
        if self.path.is_dir():
            raise BagError(f'{self.path} is a directory; give an .mcap file name')
        parent = self.path.parent
        if not parent.is_dir():
            raise BagError(f'cannot write {self.path}: folder {parent} does not exist')
        flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
        try:
            fd = os.open(self.path, flags, 0o644)
        except FileExistsError:
            raise BagExistsError(f'{self.path} exists; not overwriting it (pass --overwrite '
                                 'to replace it)') from None
        except OSError as exc:
            raise BagError(f'cannot write {self.path}: {exc.strerror}') from None
        self.chunk_size = chunk_size
        self.compression = compression
        self.tail_reserve = tail_reserve
        self._file = _KernelFile(fd)
        self._writer = Writer(self._file, chunk_size=chunk_size,  # type: ignore[arg-type]
                              compression=COMPRESSIONS[compression])
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._schema_records: list[Schema] = []
        self._channel_records: list[Channel] = []
        self.topics: dict[int, TopicCount] = {}
        self.chunks_written = 0
        self.message_count = 0
        self._chunk_opened: Optional[float] = None
        self._closed = False
        #: The first write error (None while all is well); no message is taken after it.
        self.error: Optional[BagWriteError] = None
        self._broken = False            # the file was cut back: mcap's state is not the file's
        self._uncut = False             # and cutting it back failed: leave the file alone
        self._open_bytes = 0            # uncompressed bytes of the open chunk
        self._open_messages = 0
        self._summary_records = 0       # bytes of the schemas and channels the summary repeats
        self._metadata_index_bytes = 0
        self._metadata_written = 0
        self._tail_metadata: list[Metadata] = []
        self._committed: dict[int, TopicCount] = {}    # the counts of the chunks in the file
        self._limit, self._limit_reason = 0, ''
        try:
            self._mcap(lambda: self._writer.start(profile=PROFILE, library=(
                f'{library}; {LIBRARY_IDENTIFIER}; chunk_size={chunk_size}; '
                f'compression={compression}')), 'the header')
            self._limit, self._limit_reason = self._file.room()
        except (BagWriteError, OSError):
            self._file.close()
            raise

    # Writing through mcap, cut back on a failure ------------------------------------------
    def _mcap(self, step: Callable[[], Any], what: str) -> bool:
        """Run one mcap writer step; return whether it wrote to the file.

        An OSError cuts the file back to where the step began and raises BagWriteError.
        """
        if self._broken:
            assert self.error is not None
            raise BagWriteError(f'{self.path}: not written after the earlier error '
                                f'({self.error})', self.error.errno)
        start = self._file.position
        try:
            step()
        except OSError as exc:
            raise self._fail(exc, start, what) from None
        return self._file.position != start

    def _fail(self, exc: OSError, start: int, what: str) -> BagWriteError:
        code = exc.errno or errno.EIO
        try:
            self._file.truncate(start)
            kept = f'the file is kept up to byte {start}'
        except OSError as cut:
            kept = f'and cutting it back to byte {start} failed too ({cut.strerror})'
            self._uncut = True
        self._broken = True
        for channel_id, t in self.topics.items():     # back to the chunks in the file
            self.topics[channel_id] = replace(self._committed.get(channel_id, TopicCount(
                t.topic, t.type_name)))
        self.message_count = sum(t.count for t in self.topics.values())
        self._open_bytes = self._open_messages = 0
        self._chunk_opened = None
        name = errno.errorcode.get(code, str(code))
        self.error = BagWriteError(
            f'cannot write {what} to {self.path}: {exc.strerror or exc} ({name}); {kept}',
            code)
        return self.error

    def _chunk_closed(self) -> None:
        """Count a chunk that went to the file, remember the counts it holds, look at the room."""
        self.chunks_written += 1
        self._open_bytes = self._open_messages = 0
        self._chunk_opened = None
        self._committed = {k: replace(t) for k, t in self.topics.items()}
        self._limit, self._limit_reason = self._file.room()

    def ending_size_bound(self, open_bytes: int, open_messages: int) -> int:
        """Return the most bytes the file still needs to end after an open chunk of that size.

        open_bytes: uncompressed records in the open chunk; open_messages: its messages.
        Includes tail_reserve. See the class docstring.
        """
        c = len(self._channel_records)
        comp = len(self.compression)
        chunk = 0
        if open_messages:
            chunk = (9 + 28 + 4 + comp + 8 + compressed_bound(open_bytes)   # chunk record
                     + c * 15 + 16 * open_messages)                        # message indexes
        chunks = self.chunks_written + (1 if open_messages else 0)
        summary = (13                                        # data end
                   + self._summary_records                   # schemas and channels
                   + 9 + 46 + 10 * c                         # statistics
                   + chunks * (9 + 64 + 10 * c + 4 + comp)   # chunk indexes
                   + self._metadata_index_bytes
                   + 6 * 26                                  # summary offsets
                   + 29 + len(MCAP_MAGIC))                       # footer, magic
        return chunk + summary + self.tail_reserve

    def _make_room(self, need: int, what: str) -> None:
        """Raise DiskFullError (and take no more messages) if the file cannot grow to need."""
        if need <= self._limit:
            return
        self._limit, self._limit_reason = self._file.room()
        if need <= self._limit:
            return
        code = errno.EFBIG if 'RLIMIT_FSIZE' in self._limit_reason else errno.ENOSPC
        self.error = DiskFullError(
            f'{self.path}: no more room at {size_text(self._file.position)}: '
            f'{self._limit_reason}, too little to take {what} and still end the file '
            f'({size_text(need - self._file.position)} needed); closing it keeps the '
            f'{self.message_count} messages taken', code)
        raise self.error

    @property
    def room_left(self) -> int:
        """Bytes the file can grow by now (at the last look: at the start or after a chunk)."""
        return self._limit - self._file.position

    # Channels -----------------------------------------------------------------------------
    def add_topic(self, topic: str, type_name: str, *, definition: Optional[str] = None,
                  qos_profiles: str = '', type_hash: str = '') -> int:
        """Register a topic (and its type's schema once); return its channel id.

        definition defaults to `message_definition(type_name)` from the installed .msg files.
        """
        type_name = normalize_type_name(type_name)
        if topic in self._channels:
            channel_id = self._channels[topic]
            if self.topics[channel_id].type_name != type_name:
                raise BagError(f'{topic} is already recorded as '
                               f'{self.topics[channel_id].type_name}, not {type_name}')
            return channel_id
        if type_name not in self._schemas:
            data = (message_definition(type_name) if definition is None
                    else definition).encode('utf-8')
            ids: list[int] = []
            wrote = self._mcap(lambda: ids.append(self._writer.register_schema(
                name=type_name, encoding=SCHEMA_ENCODING, data=data)), f'the schema {type_name}')
            self._schemas[type_name] = ids[0]
            self._added_record(Schema(id=ids[0], name=type_name, encoding=SCHEMA_ENCODING,
                                      data=data), wrote)
        metadata = {'offered_qos_profiles': qos_profiles, 'topic_type_hash': type_hash}
        ids = []
        schema_id = self._schemas[type_name]
        wrote = self._mcap(lambda: ids.append(self._writer.register_channel(
            topic=topic, message_encoding=MESSAGE_ENCODING, schema_id=schema_id,
            metadata=metadata)), f'the channel {topic}')
        channel_id = ids[0]
        self._channels[topic] = channel_id
        self.topics[channel_id] = TopicCount(topic, type_name)
        self._added_record(Channel(id=channel_id, topic=topic, message_encoding=MESSAGE_ENCODING,
                                   schema_id=schema_id, metadata=metadata), wrote)
        return channel_id

    def _added_record(self, record: Any, wrote: bool) -> None:
        size = _record_size(record)
        (self._schema_records if isinstance(record, Schema) else self._channel_records).append(
            record)
        self._summary_records += size
        if wrote:
            self._chunk_closed()        # the record went out in that chunk
        else:
            self._open_bytes += size

    # Messages -----------------------------------------------------------------------------
    def write(self, channel_id: int, data: bytes, log_time_ns: int,
              publish_time_ns: Optional[int] = None, sequence: int = 0) -> None:
        """Add one serialised message (CDR bytes exactly as received) to the open chunk.

        DiskFullError: no room to take it and still end the file (nothing written);
        BagWriteError: the system refused a write. Either way no more messages are taken.
        """
        if self.error is not None:
            raise BagWriteError(f'{self.path}: no more messages after: {self.error}',
                                self.error.errno)
        size = _MESSAGE_OVERHEAD + len(data)
        self._make_room(self._file.position
                        + self.ending_size_bound(self._open_bytes + size,
                                                 self._open_messages + 1),
                        f'a message of {len(data)} B')
        wrote = self._mcap(lambda: self._writer.add_message(
            channel_id=channel_id, log_time=log_time_ns, data=data,
            publish_time=log_time_ns if publish_time_ns is None else publish_time_ns,
            sequence=sequence & 0xFFFFFFFF), 'a chunk')
        t = self.topics[channel_id]
        if t.count == 0:
            t.first_log_ns = log_time_ns
        t.count += 1
        t.bytes += len(data)
        t.last_log_ns = log_time_ns
        self.message_count += 1
        if wrote:                              # that message closed a chunk
            self._chunk_closed()
        else:
            self._open_bytes += size
            self._open_messages += 1
            if self._chunk_opened is None:
                self._chunk_opened = time.monotonic()

    def flush(self) -> None:
        """Finish the open chunk (if it holds messages) and hand it to the kernel."""
        if self._broken:
            return
        if self._mcap(self._writer.flush, 'a chunk'):
            self._chunk_closed()
        self._chunk_opened = None

    def flush_if_older(self, max_age_s: float) -> bool:
        """Finish the open chunk if it was opened more than max_age_s ago; return if it did."""
        if self._chunk_opened is not None and time.monotonic() - self._chunk_opened > max_age_s:
            self.flush()
            return True
        return False

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Write a metadata record (string keys and values).

        After a write error that cut the file back, the record is kept for the ending
        `close` writes.
        """
        record = Metadata(name=name, metadata={str(k): str(v) for k, v in data.items()})
        if not self._broken:
            try:
                self._mcap(lambda: self._writer.add_metadata(record.name, record.metadata),
                           f'the metadata {name}')
                self._metadata_written += 1
                self._metadata_index_bytes += 9 + 20 + len(name.encode('utf-8'))
                return
            except BagWriteError:
                pass                           # cut back: into the ending below
        self._tail_metadata.append(record)

    @property
    def bytes_written(self) -> int:
        """Bytes in the file so far (finished chunks, header, metadata)."""
        return self._file.position

    # End ----------------------------------------------------------------------------------
    def close(self) -> None:
        """Write the last chunk, the summary and the footer; close the file. Idempotent.

        BagWriteError if the file could not be ended (it then ends after its last
        complete chunk); see the class docstring.
        """
        if self._closed:
            return
        self._closed = True
        try:
            if not self._broken:
                try:
                    wrote = self._mcap(self._writer.finish, 'the summary and footer')
                    if wrote and self._chunk_opened is not None:
                        self.chunks_written += 1
                    return
                except BagWriteError:
                    pass                       # cut back: end it without mcap below
            if not self._uncut:
                self._write_own_ending()
        finally:
            self._file.close()

    def _write_own_ending(self) -> None:
        """End a file that was cut back after a failed write, in one write (see the class)."""
        start = self._file.position
        counts = {k: t for k, t in self.topics.items() if t.count}
        first = [t.first_log_ns for t in counts.values()]
        last = [t.last_log_ns for t in counts.values()]
        builder = RecordBuilder()
        for record in self._tail_metadata:
            record.write(builder)
        DataEnd(data_section_crc=0).write(builder)
        summary_start = start + builder.count
        for schema in self._schema_records:
            schema.write(builder)
        for channel in self._channel_records:
            channel.write(builder)
        Statistics(message_count=self.message_count, schema_count=len(self._schema_records),
                   channel_count=len(self._channel_records), attachment_count=0,
                   metadata_count=self._metadata_written + len(self._tail_metadata),
                   chunk_count=self.chunks_written,
                   message_start_time=min(first) if first else 0,
                   message_end_time=max(last) if last else 0,
                   channel_message_counts={k: t.count for k, t in counts.items()}
                   ).write(builder)
        Footer(summary_start=summary_start, summary_offset_start=0, summary_crc=0).write(
            builder)
        try:
            self._file.write(builder.end() + MCAP_MAGIC)
        except OSError as exc:
            try:
                self._file.truncate(start)
            except OSError:
                pass
            assert self.error is not None
            raise BagWriteError(
                f'{self.path}: could not end the file after "{self.error}" either '
                f'({exc.strerror}); it ends after its last complete chunk at byte {start}: '
                'readable, reported incomplete', exc.errno or errno.EIO) from None

    @property
    def closed(self) -> bool:
        """Whether close() ran."""
        return self._closed

    def __enter__(self) -> 'BagWriter':
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
