"""Sequence numbers of recorded messages: read from the CDR, tracked for gaps and repeats."""

from collections.abc import Callable
from dataclasses import dataclass, field
import re
import struct
from typing import Optional

from delta_bringup.bag_errors import BagError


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
