"""MCAP bags as rosbag2 writes them (profile ros2, ros2msg schemas, CDR): write, read, recover.

ROS-free: the .msg files are found through AMENT_PREFIX_PATH (the ament index is a folder
layout), messages are never deserialised with the installed types, and sequence numbers
are read with mcap_ros2's decoder built from the bag's own schema. The recorder and the
player (bag_recorder, bag_player) add the ROS side; `delta bag info` is all here.

Crash safety: the writer sends every finished chunk straight to the kernel (no user-space
buffer), so a recorder killed with SIGKILL leaves a file whose complete chunks can all be
read back by `BagReader`, which walks the records itself and stops cleanly at the cut.

Full disk: the writer stops before the file could run out of room for its own ending
(see `BagWriter`), so a recording that fills the disk or reaches a file-size limit ends
as a complete file holding every message accepted before the stop.
"""

import argparse
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field, replace
import errno
import importlib
from io import BytesIO
import json
import os
from pathlib import Path
import re
import resource
import struct
import sys
import time
from typing import Any, Optional, Sequence

from mcap.data_stream import ReadDataStream, RecordBuilder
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
from mcap.writer import CompressionType, LIBRARY_IDENTIFIER, Writer

#: MCAP profile, schema and message encodings of rosbag2's MCAP storage.
PROFILE = 'ros2'
SCHEMA_ENCODING = 'ros2msg'
MESSAGE_ENCODING = 'cdr'
#: The line rosbag2 puts before each dependency of a ros2msg schema (then 'MSG: pkg/Type').
DEFINITION_SEPARATOR = '=' * 80
#: Default chunk size, bytes (uncompressed). At the loop's ~1 MB/s that is ~0.13 s of data:
#: what a recorder killed with SIGKILL can lose at most.
DEFAULT_CHUNK_SIZE = 128 * 1024
CHUNK_SIZE_RANGE = (1024, 64 * 1024 * 1024)
COMPRESSIONS = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                'none': CompressionType.NONE}
#: Name of the metadata record our recorder writes at the end (per-topic counts, options).
RECORDER_METADATA = 'delta_bag_record'
#: rosbag2 reads the QoS of a bag without a 'rosbag2' metadata record as format version 9
#: (string enums) or, when the record has no serialized_metadata, as version 8 (integer
#: enums, also understood by Humble and Iron). We write integers and this record.
ROSBAG2_METADATA = 'rosbag2'
#: The hardware sample, whose sequence numbers show what a recording lost.
HARDWARE_STATE_TYPE = 'delta_msgs/msg/HardwareState'

_MAGIC = b'\x89MCAP0\r\n'
_PRIMITIVE_TYPES = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
    'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'})
# rosbag2's pattern for the field types of a .msg (local_message_definition_source.cpp).
_MSG_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_ROS_NAME = r'[a-zA-Z][a-zA-Z0-9_]*'
_TYPE_NAME = re.compile(rf'^({_ROS_NAME})/(?:({_ROS_NAME})/)?({_ROS_NAME})$')
_MAX_DEFINITION_DEPTH = 50  # as rosbag2


class BagError(Exception):
    """A bag could not be written or read; the message says which file and why."""


class BagNotFoundError(BagError):
    """The file does not exist (or is not a regular file)."""


class NotMcapError(BagError):
    """The file is not MCAP (wrong magic bytes, empty)."""


class BagExistsError(BagError):
    """The output file exists and overwriting was not asked for."""


class BagWriteError(BagError):
    """Writing failed (disk full, file too large, I/O error): the writer took no more.

    `errno` is the system's error number (ENOSPC, EFBIG, EIO, ...). `BagWriter.close`
    still ends the file for what it holds.
    """

    def __init__(self, message: str, errno_value: int) -> None:
        super().__init__(message)
        self.errno = errno_value


class DiskFullError(BagWriteError):
    """Too little room is left for the next chunk and the file's ending: stopped before it.

    Nothing was written for the message refused; the file can still be ended completely.
    """


class DefinitionNotFoundError(BagError):
    """No installed .msg file for a type (or its package is not in the ament index)."""


class UnknownTopicError(BagError):
    """A topic asked for is not in the bag."""


class TypeNotInstalledError(BagError):
    """A message type has no installed Python module (its package is not built/sourced)."""


# --- message definitions ----------------------------------------------------------------
def split_type_name(type_name: str) -> tuple[str, str, str]:
    """Split 'pkg/msg/Type' or 'pkg/Type' into (pkg, 'msg', Type); ValueError otherwise."""
    match = _TYPE_NAME.match(type_name)
    if match is None:
        raise ValueError(f"not a ROS type name: '{type_name}' (expected pkg/msg/Type)")
    package, namespace, name = match.groups()
    return package, namespace or 'msg', name


def normalize_type_name(type_name: str) -> str:
    """Return the full 'pkg/msg/Type' form of 'pkg/Type' or 'pkg/msg/Type'."""
    return '/'.join(split_type_name(type_name))


def import_message_type(type_name: str) -> Any:
    """Import the generated Python class of 'pkg/msg/Type'; TypeNotInstalledError if absent."""
    try:
        package, namespace, name = split_type_name(type_name)
    except ValueError as exc:
        raise TypeNotInstalledError(str(exc)) from None
    try:
        module = importlib.import_module(f'{package}.{namespace}')
        return getattr(module, name)
    except (ImportError, AttributeError) as exc:
        raise TypeNotInstalledError(
            f"type '{package}/{namespace}/{name}' is not installed here ({exc}); build and "
            f"source the package '{package}'") from None


def ament_prefixes() -> list[Path]:
    """Return the install prefixes of AMENT_PREFIX_PATH, in order."""
    return [Path(p) for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]


def package_share_directory(package: str, prefixes: Optional[Sequence[Path]] = None) -> Path:
    """Find <prefix>/share/<package> through the ament index marker, as ament_index does."""
    search = ament_prefixes() if prefixes is None else list(prefixes)
    for prefix in search:
        marker = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / package
        if marker.is_file():
            return prefix / 'share' / package
    raise DefinitionNotFoundError(
        f"package '{package}' is not in the ament index (searched "
        f"{', '.join(map(str, search)) or 'nothing: AMENT_PREFIX_PATH is empty'})")


def _definition_dependencies(text: str, package: str) -> list[str]:
    """Return the non-primitive field types of a .msg text, sorted, as rosbag2 finds them."""
    found = set()
    for match in _MSG_FIELD_TYPE.finditer(text):
        name = match.group(1)
        if name in _PRIMITIVE_TYPES:
            continue
        found.add(name if '/' in name else f'{package}/{name}')
    return sorted(found)


def message_definition(type_name: str, prefixes: Optional[Sequence[Path]] = None) -> str:
    """Return the self-contained ros2msg text of a type, byte for byte as rosbag2 writes it.

    The type's installed .msg text (comments kept) comes first; then every dependency,
    recursively and once each (depth first, sorted by name at each level), after a line of
    80 '=' and a line 'MSG: pkg/Type' naming it as the field declaration does.
    """
    cache: dict[str, tuple[str, list[str]]] = {}

    def load(name: str) -> tuple[str, list[str]]:
        if name not in cache:
            try:
                package, namespace, short = split_type_name(name)
            except ValueError as exc:
                raise DefinitionNotFoundError(str(exc)) from None
            path = package_share_directory(package, prefixes) / namespace / f'{short}.msg'
            try:
                text = path.read_bytes().decode('utf-8')
            except FileNotFoundError:
                raise DefinitionNotFoundError(
                    f"no message definition for '{name}': {path} does not exist") from None
            cache[name] = (text, _definition_dependencies(text, package))
        return cache[name]

    seen: set[str] = set()

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            raise DefinitionNotFoundError(f'definition of {type_name} nests too deep')
        text, dependencies = load(name)
        out = [text]
        for dep in dependencies:
            if dep not in seen:
                seen.add(dep)
                out.append(f'\n{DEFINITION_SEPARATOR}\nMSG: {dep}\n')
                out.append(append(dep, depth - 1))
        return ''.join(out)

    return append(type_name, _MAX_DEFINITION_DEPTH)


# --- QoS in rosbag2's channel metadata --------------------------------------------------
@dataclass(frozen=True)
class QosOffer:
    """One publisher's offered QoS, as rmw enum integers and nanoseconds (rosbag2 format 8)."""

    history: int = 3            # RMW_QOS_POLICY_HISTORY_UNKNOWN: what discovery reports
    depth: int = 0
    reliability: int = 1        # 1 reliable, 2 best effort
    durability: int = 2         # 1 transient local, 2 volatile
    deadline_ns: int = 0
    lifespan_ns: int = 0
    liveliness: int = 1         # automatic
    liveliness_lease_duration_ns: int = 0
    avoid_ros_namespace_conventions: bool = False


RELIABLE, BEST_EFFORT = 1, 2
TRANSIENT_LOCAL, VOLATILE = 1, 2
_INFINITE_NS = 0x7FFFFFFFFFFFFFFF
_ENUM_NAMES = {
    'history': {'system_default': 0, 'keep_last': 1, 'keep_all': 2, 'unknown': 3},
    'reliability': {'system_default': 0, 'reliable': 1, 'best_effort': 2, 'unknown': 3,
                    'best_available': 4},
    'durability': {'system_default': 0, 'transient_local': 1, 'volatile': 2, 'unknown': 3,
                   'best_available': 4},
    'liveliness': {'system_default': 0, 'automatic': 1, 'manual_by_topic': 3, 'unknown': 4,
                   'best_available': 5},
}


def _duration_yaml(ns: int) -> str:
    sec, nsec = divmod(max(0, ns), 1_000_000_000)
    return f'\n    sec: {sec}\n    nsec: {nsec}'


def qos_profiles_yaml(offers: Sequence[QosOffer]) -> str:
    """Serialise offered QoS profiles as rosbag2's 'offered_qos_profiles' (integer enums)."""
    items = []
    for q in offers:
        items.append(
            f'- history: {q.history}\n  depth: {q.depth}\n  reliability: {q.reliability}\n'
            f'  durability: {q.durability}\n  deadline:{_duration_yaml(q.deadline_ns)}\n'
            f'  lifespan:{_duration_yaml(q.lifespan_ns)}\n  liveliness: {q.liveliness}\n'
            f'  liveliness_lease_duration:{_duration_yaml(q.liveliness_lease_duration_ns)}\n'
            f'  avoid_ros_namespace_conventions: '
            f'{"true" if q.avoid_ros_namespace_conventions else "false"}')
    return '\n'.join(items) if items else ''


def parse_qos_profiles(text: str) -> list[QosOffer]:
    """Parse 'offered_qos_profiles' (integer or string enums); [] when empty or unreadable."""
    if not text.strip():
        return []
    import yaml

    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError:
        return []
    if not isinstance(data, list):
        return []

    def enum(item: dict, key: str, default: int) -> int:
        value = item.get(key, default)
        if isinstance(value, str):
            return _ENUM_NAMES[key].get(value.lower(), default)
        return int(value)

    def dur(item: dict, key: str) -> int:
        value = item.get(key) or {}
        ns = int(value.get('sec', 0)) * 1_000_000_000 + int(value.get('nsec', 0))
        return min(ns, _INFINITE_NS)

    out = []
    for item in data:
        if not isinstance(item, dict):
            continue
        out.append(QosOffer(
            history=enum(item, 'history', 3), depth=int(item.get('depth', 0)),
            reliability=enum(item, 'reliability', RELIABLE),
            durability=enum(item, 'durability', VOLATILE),
            deadline_ns=dur(item, 'deadline'), lifespan_ns=dur(item, 'lifespan'),
            liveliness=enum(item, 'liveliness', 1),
            liveliness_lease_duration_ns=dur(item, 'liveliness_lease_duration'),
            avoid_ros_namespace_conventions=bool(item.get('avoid_ros_namespace_conventions',
                                                          False))))
    return out


def adapt_to_offers(offers: Sequence[QosOffer]) -> tuple[int, int]:
    """Return (reliability, durability) a subscriber needs to match every offer (rosbag2's rule).

    Reliable only when every publisher is reliable, transient local only when every one is.
    """
    if not offers:
        return RELIABLE, VOLATILE
    reliability = RELIABLE if all(o.reliability == RELIABLE for o in offers) else BEST_EFFORT
    durability = (TRANSIENT_LOCAL if all(o.durability == TRANSIENT_LOCAL for o in offers)
                  else VOLATILE)
    return reliability, durability


# --- writing ----------------------------------------------------------------------------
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
        limits = [(self.position + free, f'the filesystem has {_size_text(free)} free')]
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
                   + 29 + len(_MAGIC))                       # footer, magic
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
            f'{self.path}: no more room at {_size_text(self._file.position)}: '
            f'{self._limit_reason}, too little to take {what} and still end the file '
            f'({_size_text(need - self._file.position)} needed); closing it keeps the '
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
            self._file.write(builder.end() + _MAGIC)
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


# --- reading ----------------------------------------------------------------------------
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


def _size_text(n: int) -> str:
    return f'{n / 1e6:.2f} MB' if n >= 1e6 else f'{n / 1e3:.1f} kB' if n >= 1e3 else f'{n} B'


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
                magic = fh.read(len(_MAGIC))
        except OSError as exc:
            raise BagError(f'cannot read {self.path}: {exc.strerror}') from None
        if not magic:
            raise NotMcapError(f'{self.path} is empty, not an MCAP file')
        if magic != _MAGIC[:len(magic)] or len(magic) < len(_MAGIC):
            if magic == _MAGIC[:len(magic)]:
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
            fh.seek(len(_MAGIC))
            offset = len(_MAGIC)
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
                                                  f'({_size_text(length)}): {exc}')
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
                    magic = fh.read(len(_MAGIC))
                    if magic == _MAGIC:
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
                          f'({_size_text(max(0, available))} of {_size_text(length)} present)')
        if opcode == Opcode.CHUNK and available >= _CHUNK_HEAD.size:
            start, end, size, _ = _CHUNK_HEAD.unpack(fh.read(_CHUNK_HEAD.size))
            rep.lost_chunk = {'message_start_time': start, 'message_end_time': end,
                              'uncompressed_size': size}


def read_messages(path: 'os.PathLike[str] | str',
                  topics: Optional[Iterable[str]] = None) -> Iterator[BagMessage]:
    """Yield the messages of a bag in file order (see BagReader)."""
    return BagReader(path).messages(topics)


# --- sequence numbers -------------------------------------------------------------------
def _root_definition(schema_text: str) -> str:
    return re.split(r'^={3,}$', schema_text, maxsplit=1, flags=re.MULTILINE)[0]


def _first_field(definition: str) -> Optional[tuple[str, str]]:
    """Return (type, name) of the first field of a .msg text (constants skipped)."""
    for line in definition.splitlines():
        line = line.split('#', 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        if len(parts) >= 2 and '=' not in line:
            return parts[0], parts[1]
    return None


def seq_reader(schema_name: str, schema_text: str) -> Optional[Callable[[bytes], int]]:
    """Return a function CDR bytes -> the message's top-level `seq`, or None if it has none.

    When `seq` is the first field and a uint64 (HardwareState, HardwareCommand,
    ControllerState) it is read straight from the CDR (bytes 4..12 after the encapsulation
    header), after checking against mcap_ros2's decoder built from schema_text on the first
    message; otherwise every message is decoded with that decoder.
    """
    from mcap_ros2._dynamic import generate_dynamic

    root = _root_definition(schema_text)
    has_seq = any(f.split('#', 1)[0].split()[1:2] == ['seq']
                  for f in root.splitlines() if '=' not in f.split('#', 1)[0])
    if not has_seq:
        return None
    decoders = generate_dynamic(schema_name, schema_text)
    decode = decoders[schema_name]

    def slow(data: bytes) -> int:
        return int(decode(data).seq)

    if _first_field(root) != ('uint64', 'seq'):
        return slow

    checked = [False]
    le, be = struct.Struct('<Q'), struct.Struct('>Q')

    def fast(data: bytes) -> int:
        value = (le if data[1] & 1 else be).unpack_from(data, 4)[0]
        if not checked[0]:
            if value != slow(data):
                raise BagError(f'{schema_name}: seq read from the CDR ({value}) differs '
                               'from the decoded one')
            checked[0] = True
        return int(value)

    return fast


@dataclass
class SeqTracker:
    """Sequence numbers in arrival order: how many, which are missing, repeated or late."""

    count: int = 0
    first: Optional[int] = None
    last: Optional[int] = None
    highest: Optional[int] = None
    missing: int = 0
    duplicates_or_late: int = 0
    gaps: list[tuple[int, int]] = field(default_factory=list)   # (last seen, next seen)
    max_gaps_listed: int = 20

    def add(self, seq: int) -> int:
        """Take the next seq; return how many numbers were skipped right before it."""
        self.count += 1
        skipped = 0
        if self.highest is None:
            self.first = seq
            self.highest = seq
        elif seq > self.highest:
            skipped = seq - self.highest - 1
            if skipped:
                self.missing += skipped
                if len(self.gaps) < self.max_gaps_listed:
                    self.gaps.append((self.highest, seq))
            self.highest = seq
        else:
            self.duplicates_or_late += 1
        self.last = seq
        return skipped

    @property
    def span(self) -> int:
        """Numbers from the first to the highest, both included."""
        if self.first is None or self.highest is None:
            return 0
        return self.highest - self.first + 1

    def summary(self) -> str:
        """Describe the numbers seen in one line."""
        if self.count == 0:
            return 'no messages'
        text = (f'seq {self.first}..{self.highest}: {self.count} of {self.span}, '
                f'{self.missing} missing')
        if self.duplicates_or_late:
            text += f', {self.duplicates_or_late} repeated or out of order'
        if self.gaps:
            shown = ', '.join(f'{a}->{b}' for a, b in self.gaps[:5])
            more = '' if len(self.gaps) <= 5 else ', ...'
            text += f' (gaps after/before: {shown}{more})'
        return text


# --- inspection -------------------------------------------------------------------------
@dataclass
class TopicSummary:
    """One topic of a bag as read back."""

    topic: str
    type_name: str
    message_encoding: str
    count: int = 0
    bytes: int = 0
    first_log_ns: int = 0
    last_log_ns: int = 0
    seq: Optional[SeqTracker] = None
    qos: str = ''


@dataclass
class BagInfo:
    """Everything `delta bag info` says about a file."""

    report: ReadReport
    topics: dict[str, TopicSummary]

    @property
    def message_count(self) -> int:
        """Messages read back."""
        return sum(t.count for t in self.topics.values())

    @property
    def start_ns(self) -> int:
        """Earliest log time, ns (0 without messages)."""
        times = [t.first_log_ns for t in self.topics.values() if t.count]
        return min(times) if times else 0

    @property
    def end_ns(self) -> int:
        """Latest log time, ns (0 without messages)."""
        times = [t.last_log_ns for t in self.topics.values() if t.count]
        return max(times) if times else 0

    @property
    def duration_s(self) -> float:
        """Latest minus earliest log time, s."""
        return (self.end_ns - self.start_ns) * 1e-9

    def recorder_counts(self) -> dict[str, int]:
        """Per-topic counts the recorder stored at its end ({} if it did not finish)."""
        meta = self.report.metadata.get(RECORDER_METADATA, {})
        return {k[len('count:'):]: int(v) for k, v in meta.items() if k.startswith('count:')}

    def problems(self) -> list[str]:
        """List what is wrong with the file, one sentence each ([] for a good file)."""
        rep = self.report
        out = []
        if rep.truncated:
            out.append(f'{rep.path} is incomplete: {rep.truncation or "no footer"}.')
        out.extend(f'corrupt {c}' for c in rep.corrupt_chunks)
        if rep.orphan_messages:
            out.append(f'{rep.orphan_messages} messages refer to a channel that is not in the '
                       'file (skipped)')
        for topic, n in self.recorder_counts().items():
            got = self.topics[topic].count if topic in self.topics else 0
            if got != n:
                out.append(f'{topic}: the recorder wrote {n} messages, {got} read back')
        if rep.statistics is not None and rep.statistics.message_count != rep.messages:
            out.append(f'the summary counts {rep.statistics.message_count} messages, the data '
                       f'section holds {rep.messages}')
        return out

    def lost_text(self) -> str:
        """For a cut file: what was recovered and what is lost, in words ('' if complete)."""
        rep = self.report
        if rep.complete:
            return ''
        end = self.end_ns
        lines = [f'recovered: {self.message_count} messages in {rep.chunks} complete chunks '
                 f'(bytes 0..{rep.end_offset} of {rep.size}), log time up to '
                 f'{_time_text(end)}']
        if rep.data_end:
            lines.append('lost: only the summary section (indexes, statistics); every '
                         'message is there')
            return '\n'.join(lines)
        if rep.lost_chunk is not None:
            c = rep.lost_chunk
            lines.append(
                f'lost: the chunk that was being written ({_size_text(c["uncompressed_size"])}'
                f' uncompressed, messages logged {_time_text(c["message_start_time"])} to '
                f'{_time_text(c["message_end_time"])}) and whatever the recorder held after it')
        else:
            lines.append('lost: the messages the recorder held in its open chunk when it '
                         f'stopped (logged after {_time_text(end)}; at most one chunk'
                         f'{_chunk_size_hint(rep.library)})')
        lines.append("also missing: the recorder's per-topic counts and the summary (it did "
                     'not finish: killed?)')
        return '\n'.join(lines)


def _chunk_size_hint(library: str) -> str:
    match = re.search(r'chunk_size=(\d+)', library)
    return f', {_size_text(int(match.group(1)))} uncompressed' if match else ''


def _time_text(ns: int) -> str:
    if ns == 0:
        return '-'
    return time.strftime('%Y-%m-%d %H:%M:%S', time.localtime(ns // 1_000_000_000)) + \
        f'.{(ns % 1_000_000_000) // 1_000_000:03d}'


def bag_info(path: 'os.PathLike[str] | str', seq_types: Optional[Iterable[str]] = None) -> BagInfo:
    """Read a whole bag: per-topic counts and times, and seq analysis of seq-bearing types.

    seq_types limits the sequence analysis to those types (default: every type with a
    top-level `seq` field); the numbers come from the bag's own schemas.
    """
    reader = BagReader(path)
    wanted_types = set(map(normalize_type_name, seq_types)) if seq_types is not None else None
    topics: dict[str, TopicSummary] = {}
    readers: dict[int, Optional[Callable[[bytes], int]]] = {}
    for msg in reader.messages():
        summary = topics.get(msg.topic)
        if summary is None:
            channel = reader.report.channels[msg.channel_id]
            summary = TopicSummary(msg.topic, msg.type_name, channel.message_encoding,
                                   qos=channel.metadata.get('offered_qos_profiles', ''))
            topics[msg.topic] = summary
            schema = reader.report.schemas.get(channel.schema_id)
            fn = None
            if (schema is not None and schema.encoding == SCHEMA_ENCODING
                    and channel.message_encoding == MESSAGE_ENCODING
                    and (wanted_types is None or schema.name in wanted_types)):
                try:
                    fn = seq_reader(schema.name, schema.data.decode('utf-8'))
                except Exception as exc:  # noqa: BLE001 - a foreign schema mcap_ros2 rejects
                    print(f'warning: {msg.topic}: cannot decode {schema.name}: {exc}',
                          file=sys.stderr)
            readers[msg.channel_id] = fn
            if fn is not None:
                summary.seq = SeqTracker()
        if summary.count == 0:
            summary.first_log_ns = msg.log_time_ns
        summary.count += 1
        summary.bytes += len(msg.data)
        summary.first_log_ns = min(summary.first_log_ns, msg.log_time_ns)
        summary.last_log_ns = max(summary.last_log_ns, msg.log_time_ns)
        fn = readers.get(msg.channel_id)
        if fn is not None and summary.seq is not None:
            summary.seq.add(fn(msg.data))
    rep = reader.report
    for channel in rep.channels.values():       # topics with no message at all
        if channel.topic not in topics:
            schema = rep.schemas.get(channel.schema_id)
            topics[channel.topic] = TopicSummary(
                channel.topic, schema.name if schema else '', channel.message_encoding,
                qos=channel.metadata.get('offered_qos_profiles', ''))
    return BagInfo(rep, dict(sorted(topics.items())))


def format_info(info: BagInfo) -> str:
    """Render a BagInfo as `delta bag info` prints it."""
    rep = info.report
    state = 'complete' if rep.complete else 'INCOMPLETE (recorder did not finish)'
    lines = [
        f'file:        {rep.path} ({_size_text(rep.size)}, {state})',
        f'profile:     {rep.profile or "-"}; written by {rep.library or "-"}',
        f'messages:    {info.message_count} in {rep.chunks} chunks',
        f'duration:    {info.duration_s:.3f} s ({_time_text(info.start_ns)} to '
        f'{_time_text(info.end_ns)})',
        'topics:',
    ]
    width = max([len(t) for t in info.topics] + [10])
    twidth = max([len(t.type_name) for t in info.topics.values()] + [10])
    for t in info.topics.values():
        rate = ''
        if t.count > 1 and t.last_log_ns > t.first_log_ns:
            rate = f'{(t.count - 1) / ((t.last_log_ns - t.first_log_ns) * 1e-9):8.1f} Hz'
        lines.append(f'  {t.topic:{width}s}  {t.type_name:{twidth}s}  {t.count:8d} msgs {rate}')
        if t.seq is not None and t.seq.count:
            lines.append(f'  {"":{width}s}  {t.seq.summary()}')
    counts = info.recorder_counts()
    if counts:
        meta = rep.metadata.get(RECORDER_METADATA, {})
        lines.append(f'recorder:    stopped by {meta.get("stopped_by", "?")}, '
                     f'{sum(counts.values())} messages written')
        if meta.get('write_error'):
            lines.append('recorder:    the recording ended early, the file is complete up to '
                         f'the stop: {meta["write_error"]}')
    lost = info.lost_text()
    if lost:
        lines.append(lost)
    for problem in info.problems():
        lines.append(f'problem:     {problem}')
    return '\n'.join(lines)


def info_json(info: BagInfo) -> dict[str, Any]:
    """Return a BagInfo as JSON-able data."""
    rep = info.report
    return {
        'path': str(rep.path), 'size': rep.size, 'complete': rep.complete,
        'data_end': rep.data_end, 'chunks': rep.chunks, 'end_offset': rep.end_offset,
        'truncation': rep.truncation, 'lost_chunk': rep.lost_chunk,
        'message_count': info.message_count, 'duration_s': info.duration_s,
        'start_ns': info.start_ns, 'end_ns': info.end_ns, 'problems': info.problems(),
        'recorder': rep.metadata.get(RECORDER_METADATA, {}),
        'topics': {t.topic: {
            'type': t.type_name, 'count': t.count, 'bytes': t.bytes,
            'first_log_ns': t.first_log_ns, 'last_log_ns': t.last_log_ns,
            'seq': None if t.seq is None else {
                'first': t.seq.first, 'last': t.seq.highest, 'count': t.seq.count,
                'missing': t.seq.missing, 'repeated_or_late': t.seq.duplicates_or_late,
                'gaps': t.seq.gaps}}
            for t in info.topics.values()},
    }


# --- `delta bag` ------------------------------------------------------------------------
#: Exit code of `delta bag info` for a file that is readable but incomplete.
EXIT_INCOMPLETE = 3


def info_main(argv: Sequence[str]) -> int:
    """`delta bag info FILE [--json]`: topics, counts, duration, seq gaps, what a cut lost."""
    parser = argparse.ArgumentParser(prog='delta bag info', description=(
        'Describe an MCAP bag: topics, types, counts, duration, sequence gaps of seq-bearing '
        'messages; for a file whose recorder was killed, what was recovered and what is '
        'lost. Exit code 0 for a complete file, 3 for an incomplete one, 1 if unreadable.'))
    parser.add_argument('file', type=Path)
    parser.add_argument('--json', action='store_true', help='print JSON instead of text')
    args = parser.parse_args(list(argv))
    try:
        info = bag_info(args.file)
    except BagError as exc:
        print(f'delta bag info: {exc}', file=sys.stderr)
        return 1
    print(json.dumps(info_json(info), indent=2) if args.json else format_info(info))
    if info.report.truncated:
        print(f'delta bag info: warning: {args.file} is incomplete (see above)',
              file=sys.stderr)
        return EXIT_INCOMPLETE
    return 1 if info.problems() else 0


# Subcommand -> (module, function): the ROS ones are imported only when asked for.
BAG_COMMANDS: dict[str, tuple[str, str, str]] = {
    'record': ('delta_bringup.bag_recorder', 'record_main',
               'record topics of the graph into an MCAP file'),
    'play': ('delta_bringup.bag_player', 'play_main',
             'republish a bag with its timing, scaled, or as fast as possible'),
    'info': ('delta_bringup.bagfile', 'info_main',
             'topics, counts, duration, sequence gaps; what a killed recorder lost'),
}


def bag_main(argv: Sequence[str]) -> int:
    """`delta bag record|play|info ...`: dispatch to the subcommand."""
    args = list(argv)
    if not args or args[0] in ('-h', '--help'):
        print('usage: delta bag {record,play,info} ...\n\nMCAP bags (rosbag2-compatible).\n')
        for name, (_, _, text) in BAG_COMMANDS.items():
            print(f'  {name:8s} {text}')
        return 0 if args else 2
    if args[0] not in BAG_COMMANDS:
        print(f"delta bag: unknown subcommand '{args[0]}' (one of: {', '.join(BAG_COMMANDS)})",
              file=sys.stderr)
        return 2
    module, func, _ = BAG_COMMANDS[args[0]]
    handler: Callable[[Sequence[str]], int] = getattr(importlib.import_module(module), func)
    return handler(args[1:])
