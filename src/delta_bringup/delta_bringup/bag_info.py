"""What `delta bag info` says about a file: per-topic counts, times, seq gaps, what a cut lost."""

from collections.abc import Callable, Iterable
from dataclasses import dataclass
import os
import re
import sys
import time
from typing import Any, Optional

from delta_bringup.bag_format import (
    MESSAGE_ENCODING,
    normalize_type_name,
    RECORDER_METADATA,
    SCHEMA_ENCODING,
    size_text,
)
from delta_bringup.bag_reader import BagReader, ReadReport
from delta_bringup.bag_seq import seq_reader, SeqTracker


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
                f'lost: the chunk that was being written ({size_text(c["uncompressed_size"])}'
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
    return f', {size_text(int(match.group(1)))} uncompressed' if match else ''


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
        f'file:        {rep.path} ({size_text(rep.size)}, {state})',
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
