"""BagWriter on a full disk: a file-size limit or a small filesystem ends a complete bag (no ROS).

Each case writes in a child process (the limit is the child's own: RLIMIT_FSIZE with
SIGXFSZ ignored, so a write past it raises EFBIG; or a tmpfs of a few hundred kB mounted
in a private mount namespace), then reads the file back here: complete, every message
the writer took there, in order, and nothing else.
"""

import json
import os
from pathlib import Path
import shutil
import subprocess
import sys

from mcap.reader import make_reader
import pytest

from delta_bringup import bagfile
from delta_bringup.bagfile import BagReader

SRC = str(Path(bagfile.__file__).resolve().parents[1])
TOPIC = '/delta/seq'
#: The payload: a CDR header, a uint64 seq, then random (incompressible) bytes.
WRITER = r"""
import json, random, resource, signal, struct, sys
sys.path.insert(0, sys.argv[1])
from delta_bringup import bagfile

path, limit, compression, blind = sys.argv[2], int(sys.argv[3]), sys.argv[4], sys.argv[5]
if limit:
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.RLIM_INFINITY))
if blind != 'no':
    # The room check sees no limit: the system's refusal is what stops the writer.
    bagfile._KernelFile.room = lambda self: (1 << 62, 'no look')
rng = random.Random(7)
w = bagfile.BagWriter(path, chunk_size=4096, compression=compression)
ch = w.add_topic('/delta/seq', 'test_msgs/msg/Seq', definition='uint64 seq\nuint8[] pad\n')
out = {'taken': 0}
try:
    while True:
        n = out['taken']
        w.write(ch, b'\x00\x01\x00\x00' + struct.pack('<Q', n) + rng.randbytes(120), 1000 + n)
        out['taken'] = n + 1
except bagfile.BagWriteError as exc:
    out.update(error=str(exc), errno=exc.errno, kind=type(exc).__name__,
               counted=w.message_count, position=w.bytes_written)
if blind == 'and-no-room-to-end':
    resource.setrlimit(resource.RLIMIT_FSIZE, (w.bytes_written, resource.RLIM_INFINITY))
w.add_metadata(bagfile.RECORDER_METADATA, {'count:/delta/seq': str(w.message_count),
                                           'stopped_by': 'write error'})
try:
    w.close()
    out['closed'] = 'ok'
except bagfile.BagWriteError as exc:
    out['closed'] = str(exc)
print(json.dumps(out))
"""


def write_until_full(path: Path, limit: int = 0, compression: str = 'zstd',
                     blind: str = 'no', wrap: tuple[str, ...] = ()) -> dict:
    """Run the writer in a child process; return what it reports (JSON on its stdout)."""
    args = [WRITER, SRC, str(path), str(limit), compression, blind]
    # wrap: a shell command that runs `python -c "$0" "$@"` (the writer and its arguments).
    argv = [*wrap, *args] if wrap else [sys.executable, '-c', *args]
    result = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout.strip().splitlines()[-1])


def seqs(path: Path) -> list[int]:
    """Return the seq of every message of the file, in file order."""
    return [int.from_bytes(m.data[4:12], 'little') for m in BagReader(path).messages()]


def assert_complete_with(path: Path, count: int) -> bagfile.BagInfo:
    """Check the file is complete and holds exactly messages 0..count-1, in order."""
    info = bagfile.bag_info(path)
    assert info.report.complete, info.report.truncation
    assert info.problems() == [], info.problems()
    assert info.message_count == count
    assert seqs(path) == list(range(count))
    assert info.recorder_counts() == {TOPIC: count}
    assert bagfile.info_main([str(path)]) == 0
    # mcap's own reader, through the summary (or its linear fallback), finds the same.
    with open(path, 'rb') as fh:
        reader = make_reader(fh)
        assert sum(1 for _ in reader.iter_messages()) == count
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == count
    return info


@pytest.mark.parametrize('compression', ['zstd', 'lz4', 'none'])
def test_a_file_size_limit_ends_a_complete_bag_with_every_message_taken(
        tmp_path: Path, compression: str) -> None:
    path = tmp_path / 'limited.mcap'
    limit = 300_000
    out = write_until_full(path, limit, compression)
    # The writer stopped by itself before the limit, saying why and with EFBIG...
    assert out['kind'] == 'DiskFullError' and out['errno'] == 27, out
    assert 'RLIMIT_FSIZE' in out['error'] and f'{limit} B' in out['error'], out['error']
    assert out['closed'] == 'ok'
    # ... and only so close to it that the room kept for the ending is what is left.
    size = path.stat().st_size
    assert size <= limit
    assert limit - size < bagfile.DEFAULT_TAIL_RESERVE + 3 * 4096, (limit, size)
    # Every message it took is there, once, in order; the file is complete.
    assert out['taken'] > 1000
    assert_complete_with(path, out['taken'])


def test_a_refused_write_is_cut_back_and_the_writer_ends_the_file(tmp_path: Path) -> None:
    path = tmp_path / 'refused.mcap'
    out = write_until_full(path, 300_000, blind='yes')
    # The system refused a chunk half way (EFBIG): the writer cut it off again ...
    assert out['kind'] == 'BagWriteError' and out['errno'] == 27, out
    assert 'File too large' in out['error'] and 'kept up to byte' in out['error']
    assert out['closed'] == 'ok'
    # ... lost only the messages of that chunk (at most one chunk of 4 kB) ...
    per_chunk = 4096 // (120 + 12 + 31) + 1
    assert 0 < out['taken'] - out['counted'] <= per_chunk, out
    # ... and ended the file with its own summary: complete, the counts of what is there.
    info = assert_complete_with(path, out['counted'])
    assert info.report.data_end and not info.report.chunk_indexes


def test_an_ending_that_does_not_fit_leaves_the_last_complete_chunk(tmp_path: Path) -> None:
    path = tmp_path / 'no_room_to_end.mcap'
    out = write_until_full(path, 300_000, blind='and-no-room-to-end')
    assert 'could not end the file' in out['closed'] and 'readable' in out['closed'], out
    # No half record: the file ends after its last complete chunk, every message there.
    reader = BagReader(path)
    got = [int.from_bytes(m.data[4:12], 'little') for m in reader.messages()]
    assert reader.report.truncation.startswith('the file ends after a complete record')
    assert got == list(range(out['counted']))
    assert path.stat().st_size == out['position']


def _can_mount_tmpfs(tmp_path: Path) -> bool:
    if shutil.which('unshare') is None or os.geteuid() != 0:
        return False
    probe = tmp_path / 'probe'
    probe.mkdir()
    result = subprocess.run(['unshare', '--mount', '--propagation', 'private', 'sh', '-c',
                             f'mount -t tmpfs -o size=64k none {probe}'],
                            capture_output=True, timeout=30)
    return result.returncode == 0


def test_a_full_filesystem_ends_a_complete_bag(tmp_path: Path) -> None:
    if not _can_mount_tmpfs(tmp_path):
        pytest.skip('needs root and unshare to mount a private tmpfs')
    mnt = tmp_path / 'small'
    mnt.mkdir()
    script = (f'mount -t tmpfs -o size=256k none {mnt} && {sys.executable} -c "$0" "$@"; '
              f'rc=$?; cp {mnt}/full.mcap {tmp_path}/full.mcap; exit $rc')
    # The tmpfs lives in the child's own mount namespace: it goes when the child does.
    out = write_until_full(mnt / 'full.mcap', wrap=(
        'unshare', '--mount', '--propagation', 'private', 'sh', '-c', script))
    assert out['kind'] == 'DiskFullError' and out['errno'] == 28, out
    assert 'the filesystem has' in out['error'] and 'free' in out['error'], out['error']
    assert out['closed'] == 'ok'
    assert not any(mnt.iterdir())              # nothing was mounted here for us
    assert_complete_with(tmp_path / 'full.mcap', out['taken'])
