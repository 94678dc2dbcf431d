"""bagfile: ros2msg schemas, round trips, cut files, seq analysis, bad input (no ROS)."""

from io import BytesIO
import os
from pathlib import Path
import random
import signal
import struct
import subprocess
import sys
import time
from types import ModuleType

from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader
from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic
from mcap_ros2.decoder import DecoderFactory
import pytest

from delta_bringup import (
    bag_cli,
    bag_errors,
    bag_format,
    bag_info,
    bag_qos,
    bag_reader,
    bag_seq,
    bag_writer,
    bagfile,
)
from delta_bringup.bagfile import (
    BagError,
    BagExistsError,
    BagNotFoundError,
    BagReader,
    BagWriter,
    DefinitionNotFoundError,
    NotMcapError,
    QosOffer,
    SeqTracker,
)

ROOT = Path(__file__).resolve().parents[3]
COMMITTED = ROOT / 'bags' / 'hold_and_gain_step.mcap'
SEP = '=' * 80
HS = 'delta_msgs/msg/HardwareState'
TIME_MSG = '# seconds\nint32 sec\n\n# nanoseconds\nuint32 nanosec\n'


# --- fixtures -------------------------------------------------------------------------------
def make_prefix(root: Path, files: dict[str, str]) -> Path:
    """Make an ament prefix at root holding {'pkg/Type': msg text}; return root."""
    for name, text in files.items():
        package, type_name = name.split('/')
        marker = root / 'share' / 'ament_index' / 'resource_index' / 'packages' / package
        marker.parent.mkdir(parents=True, exist_ok=True)
        marker.write_text('')
        msg = root / 'share' / package / 'msg' / f'{type_name}.msg'
        msg.parent.mkdir(parents=True, exist_ok=True)
        msg.write_text(text)
    return root


@pytest.fixture
def delta_prefix(tmp_path: Path) -> list[Path]:
    """Make an ament prefix with the source tree's delta_msgs and builtin_interfaces/Time."""
    files = {f'delta_msgs/{p.stem}': p.read_text()
             for p in (ROOT / 'src' / 'delta_msgs' / 'msg').glob('*.msg')}
    files['builtin_interfaces/Time'] = TIME_MSG
    files['builtin_interfaces/Duration'] = TIME_MSG
    files['geometry_msgs/Vector3'] = 'float64 x\nfloat64 y\nfloat64 z\n'
    return [make_prefix(tmp_path / 'prefix', files)]


@pytest.fixture
def hs_definition(delta_prefix: list[Path]) -> str:
    return bagfile.message_definition(HS, delta_prefix)


def hardware_state_cdr(seq: int, big_endian: bool = False) -> bytes:
    """Return a HardwareState in CDR, laid out by hand from HardwareState.msg (known good).

    seq u64 @0, stamp (i32 sec, u32 nanosec) @8, three float64[3] @16, finger position and
    velocity @88, tactile_force[2] @104, status and missed_commands (u32) @120: 128 bytes
    after the 4-byte encapsulation header (00 01 = CDR little endian).
    """
    e = '>' if big_endian else '<'
    body = struct.pack(
        f'{e}QiI9dddddII', seq, (1000 + seq // 1100) % 2**31, (seq % 1100) * 909091,
        0.49175 + 1e-6 * seq, -0.25, 1.0 / 3.0, 1.5, -2.5e-9, 5.0, -1.1001, 7.2, -7.2,
        0.0314, -0.002, 0.125, 3.75, 1 | 128, (7 + seq) % 2**32)
    return (b'\x00\x00' if big_endian else b'\x00\x01') + b'\x00\x00' + body


def write_bag(path: Path, definition: str, n: int = 2000, chunk_size: int = 4096,
              compression: str = 'zstd') -> list[tuple[str, int, bytes]]:
    """Write n messages on three topics of different sizes; return (topic, log, data)."""
    rng = random.Random(7)
    written = []
    with BagWriter(path, chunk_size=chunk_size, compression=compression) as w:
        state = w.add_topic('/delta/hardware/state', HS, definition=definition)
        blob = w.add_topic('/delta/blob', 'pkg_b/msg/Leaf', definition='uint8[] data\n')
        slow = w.add_topic('/delta/slow', 'pkg_b/msg/Leaf', definition='uint8[] data\n')
        seq = 0
        for k in range(n):
            t = 1_700_000_000_000_000_000 + k * 300_000
            if k % 3 == 0:
                channel, topic, data = blob, '/delta/blob', rng.randbytes(rng.randint(1, 600))
            elif k % 50 == 1:
                channel, topic, data = slow, '/delta/slow', b'\x00\x01\x00\x00' + bytes(8)
            else:
                channel, topic, data = state, '/delta/hardware/state', hardware_state_cdr(seq)
                seq += 1
            w.write(channel, data, t, t - 1000, k)
            written.append((topic, t, data))
        w.add_metadata('test', {'n': str(n)})
    return written


# --- message definitions --------------------------------------------------------------------
BAG_MODULES = (bag_cli, bag_errors, bag_format, bag_info, bag_qos, bag_reader, bag_seq,
               bag_writer)


def defined_names(module: ModuleType) -> list[str]:
    """Return the public names a module's own top level defines (classes, functions, names)."""
    import ast

    out = []
    for node in ast.parse(Path(str(module.__file__)).read_text()).body:
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            out.append(node.name)
        elif isinstance(node, ast.Assign):
            out.extend(t.id for t in node.targets if isinstance(t, ast.Name))
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            out.append(node.target.id)
    return [n for n in out if not n.startswith('_')]


@pytest.mark.parametrize('module', BAG_MODULES, ids=lambda m: m.__name__)
def test_bagfile_reexports_every_public_name_of_the_bag_modules(module: ModuleType) -> None:
    """Whatever a bag_* module defines publicly is the same object in bagfile."""
    names = defined_names(module)
    assert names, module.__name__
    for name in names:
        assert getattr(bagfile, name, None) is getattr(module, name), (module.__name__, name)
    assert set(names) <= set(bagfile.__all__), set(names) - set(bagfile.__all__)


def test_definition_is_rosbag2s_layout_depth_first_sorted_once_each(tmp_path: Path) -> None:
    outer = ('# Outer: comments and constants are kept\nuint8 LIMIT = 3  # a constant\n'
             'pkg_b/Leaf leaf\nInner[] inners\nInner[2] pair\nstring<=8 short\n')
    inner = '# Inner\npkg_b/Leaf leaf\nbuiltin_interfaces/Time stamp\nfloat64 x 0.5\n'
    leaf = 'int32 v  # value\n'
    prefix = make_prefix(tmp_path, {'pkg_a/Outer': outer, 'pkg_a/Inner': inner,
                                    'pkg_b/Leaf': leaf, 'builtin_interfaces/Time': TIME_MSG})
    text = bagfile.message_definition('pkg_a/msg/Outer', [prefix])
    expected = (outer + f'\n{SEP}\nMSG: pkg_a/Inner\n' + inner
                + f'\n{SEP}\nMSG: builtin_interfaces/Time\n' + TIME_MSG
                + f'\n{SEP}\nMSG: pkg_b/Leaf\n' + leaf)
    assert text == expected
    # Self-contained: mcap_ros2 builds an encoder and a decoder from it alone.
    encode = serialize_dynamic('pkg_a/msg/Outer', text)['pkg_a/msg/Outer']
    decode = generate_dynamic('pkg_a/msg/Outer', text)['pkg_a/msg/Outer']
    value = {'leaf': {'v': -5}, 'inners': [{'leaf': {'v': 1}, 'stamp': {'sec': 2, 'nanosec': 3},
                                            'x': 4.5}],
             'pair': [{'leaf': {'v': 6}, 'stamp': {'sec': 7, 'nanosec': 8}, 'x': 9.0}] * 2,
             'short': 'abc'}
    back = decode(encode(value))
    assert back.leaf.v == -5 and back.inners[0].stamp.nanosec == 3 and back.pair[1].x == 9.0
    assert back.short == 'abc'


def test_definition_of_installed_hardware_state_is_the_msg_file_plus_time() -> None:
    try:
        share = bagfile.package_share_directory('delta_msgs')
        time_share = bagfile.package_share_directory('builtin_interfaces')
    except DefinitionNotFoundError:
        pytest.skip('workspace not sourced (AMENT_PREFIX_PATH)')
    text = bagfile.message_definition('delta_msgs/HardwareState')
    assert text == ((share / 'msg' / 'HardwareState.msg').read_text()
                    + f'\n{SEP}\nMSG: builtin_interfaces/Time\n'
                    + (time_share / 'msg' / 'Time.msg').read_text())


def test_missing_definition_names_the_type_and_the_package(tmp_path: Path) -> None:
    prefix = make_prefix(tmp_path, {'pkg_a/Broken': 'pkg_c/Nope n\n', 'pkg_a/Ok': 'bool b\n'})
    with pytest.raises(DefinitionNotFoundError, match="package 'pkg_c' is not in the ament"):
        bagfile.message_definition('pkg_a/msg/Broken', [prefix])
    with pytest.raises(DefinitionNotFoundError, match="no message definition for 'pkg_a/Gone'"):
        bagfile.message_definition('pkg_a/Gone', [prefix])
    with pytest.raises(DefinitionNotFoundError, match='not a ROS type name'):
        bagfile.message_definition('no-slash', [prefix])


# --- the schema decodes known-good CDR without delta_msgs --------------------------------------
DECODE_SCRIPT = r"""
import json, sys
try:
    import delta_msgs  # noqa: F401
    sys.exit('delta_msgs is importable here; the test would prove nothing')
except ImportError:
    pass
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
out = []
with open(sys.argv[1], 'rb') as f:
    reader = make_reader(f, decoder_factories=[DecoderFactory()])
    for schema, channel, message, m in reader.iter_decoded_messages():
        out.append([m.seq, m.stamp.sec, m.stamp.nanosec, list(m.servo_angle),
                    list(m.servo_velocity), list(m.servo_torque), m.finger_position,
                    m.finger_velocity, list(m.tactile_force), m.status, m.missed_commands])
print(json.dumps(out))
"""


def test_schema_alone_decodes_known_good_cdr_in_a_process_without_delta_msgs(
        tmp_path: Path, hs_definition: str) -> None:
    path = tmp_path / 'hs.mcap'
    with BagWriter(path) as w:
        ch = w.add_topic('/delta/hardware/state', HS, definition=hs_definition)
        for seq in (0, 1, 12345):
            w.write(ch, hardware_state_cdr(seq), 10 + seq)
    env = {k: v for k, v in os.environ.items() if k not in ('PYTHONPATH', 'AMENT_PREFIX_PATH')}
    result = subprocess.run([sys.executable, '-c', DECODE_SCRIPT, str(path)], cwd=tmp_path,
                            env=env, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    import json

    rows = json.loads(result.stdout.strip().splitlines()[-1])
    assert [r[0] for r in rows] == [0, 1, 12345]
    seq, sec, nsec, angle, vel, torque, fp, fv, tactile, status, missed = rows[2]
    assert (sec, nsec) == (1000 + 12345 // 1100, (12345 % 1100) * 909091)
    assert angle == [0.49175 + 1e-6 * 12345, -0.25, 1.0 / 3.0]
    assert vel == [1.5, -2.5e-9, 5.0] and torque == [-1.1001, 7.2, -7.2]
    assert (fp, fv, tactile) == (0.0314, -0.002, [0.125, 3.75])
    assert (status, missed) == (129, 7 + 12345)


@pytest.mark.ros
def test_known_good_cdr_is_what_rclpy_makes_of_the_same_message() -> None:
    serialization = pytest.importorskip('rclpy.serialization')
    msgs = pytest.importorskip('delta_msgs.msg')
    cdr = hardware_state_cdr(4242)
    msg = serialization.deserialize_message(cdr, msgs.HardwareState)
    assert msg.seq == 4242 and msg.missed_commands == 7 + 4242
    assert list(msg.tactile_force) == [0.125, 3.75]
    # serialize_message appends non-CDR bytes that vary per run; the CDR is the prefix.
    raw = serialization.serialize_message(msg)
    assert raw[:len(cdr)] == cdr


# --- round trip -----------------------------------------------------------------------------
@pytest.mark.parametrize('compression', ['zstd', 'lz4', 'none'])
def test_round_trip_is_exact_and_readable_by_mcap(tmp_path: Path, hs_definition: str,
                                                  compression: str) -> None:
    path = tmp_path / 'rt.mcap'
    written = write_bag(path, hs_definition, compression=compression)
    reader = BagReader(path)
    got = list(reader.messages())
    assert [(m.topic, m.log_time_ns, m.data) for m in got] == written
    assert [m.publish_time_ns for m in got] == [t - 1000 for _, t, _ in written]
    assert [m.sequence for m in got] == list(range(len(written)))
    rep = reader.report
    assert rep.complete and rep.data_end and not rep.corrupt_chunks
    assert rep.profile == 'ros2' and f'compression={compression}' in rep.library
    assert rep.metadata['test'] == {'n': '2000'}
    assert {s.name: s.encoding for s in rep.schemas.values()} == {
        HS: 'ros2msg', 'pkg_b/msg/Leaf': 'ros2msg'}
    assert {c.message_encoding for c in rep.channels.values()} == {'cdr'}
    # The mcap library reads the same file through its summary and indexes.
    with open(path, 'rb') as fh:
        mreader = make_reader(fh, decoder_factories=[DecoderFactory()])
        summary = mreader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == len(written)
        assert summary.statistics.chunk_count == rep.chunks > 10
        seqs = [m.seq for _, c, _, m in mreader.iter_decoded_messages(
            topics=['/delta/hardware/state'])]
    n_state = sum(1 for t, _, _ in written if t == '/delta/hardware/state')
    assert seqs == list(range(n_state))
    info = bagfile.bag_info(path)
    assert info.problems() == []
    state = info.topics['/delta/hardware/state']
    assert state.count == n_state and state.seq is not None
    assert (state.seq.first, state.seq.highest, state.seq.missing) == (0, n_state - 1, 0)


# --- cut files ------------------------------------------------------------------------------
def chunk_truth(path: Path) -> list[tuple[int, int, list[bytes], tuple[int, int]]]:
    """(start, end, message data, log-time range) of every chunk, from mcap's chunk index."""
    data = path.read_bytes()
    with open(path, 'rb') as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    out = []
    for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        start, end = ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length
        records = StreamReader(BytesIO(data[start:end]), skip_magic=True).records
        msgs = []
        try:
            for record in records:
                if isinstance(record, Message):
                    msgs.append(record.data)
        except Exception:  # noqa: BLE001 - the stream ends after the one chunk
            pass
        out.append((start, end, msgs, (ci.message_start_time, ci.message_end_time)))
    return out


@pytest.mark.parametrize('compression', ['zstd', 'none'])
def test_cut_file_gives_back_exactly_the_complete_chunks(tmp_path: Path, hs_definition: str,
                                                         compression: str) -> None:
    path = tmp_path / 'full.mcap'
    write_bag(path, hs_definition, compression=compression)
    full = path.read_bytes()
    chunks = chunk_truth(path)
    assert len(chunks) > 10
    first, middle, last = chunks[0], chunks[len(chunks) // 2], chunks[-1]
    cuts = [12, 40, first[0], first[0] + 20, first[0] + 40, first[1], first[1] + 5,
            middle[0] + (middle[1] - middle[0]) // 2, middle[1], last[1] - 1, last[1],
            last[1] + 30, len(full) - 40, len(full) - 8, len(full) - 1]
    for cut in cuts:
        cut_path = tmp_path / f'cut_{cut}.mcap'
        cut_path.write_bytes(full[:cut])
        reader = BagReader(cut_path)
        got = [m.data for m in reader.messages()]
        complete = [c for c in chunks if c[1] <= cut]
        expected = [d for c in complete for d in c[2]]
        assert got == expected, f'cut at {cut}: {len(got)} messages, expected {len(expected)}'
        rep = reader.report
        assert rep.truncated and rep.chunks == len(complete), cut
        assert rep.truncation, cut
        inside = [c for c in chunks if c[0] < cut < c[1]]
        if inside and cut - inside[0][0] >= 9 + 28:
            lost = rep.lost_chunk
            assert lost is not None and (lost['message_start_time'],
                                         lost['message_end_time']) == inside[0][3], cut
        info = bagfile.bag_info(cut_path)
        assert any('incomplete' in p for p in info.problems()), cut
        lost_text = info.lost_text()
        assert lost_text.startswith(f'recovered: {len(expected)} messages in {len(complete)} '
                                    'complete chunks'), (cut, lost_text)
        assert 'lost:' in lost_text
    assert BagReader(path).scan().complete


def test_corrupt_chunk_is_reported_and_the_others_are_read(tmp_path: Path,
                                                           hs_definition: str) -> None:
    path = tmp_path / 'full.mcap'
    written = write_bag(path, hs_definition, compression='none')
    chunks = chunk_truth(path)
    data = bytearray(path.read_bytes())
    bad = chunks[3]
    data[(bad[0] + bad[1]) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    reader = BagReader(path)
    got = [m.data for m in reader.messages()]
    assert got == [d for i, c in enumerate(chunks) if i != 3 for d in c[2]]
    assert len(reader.report.corrupt_chunks) == 1 and 'crc' in reader.report.corrupt_chunks[0]
    assert len(got) == len(written) - len(bad[2])
    assert any('corrupt' in p for p in bagfile.bag_info(path).problems())


def test_an_open_writer_has_every_finished_chunk_on_disk(tmp_path: Path,
                                                         hs_definition: str) -> None:
    """What a SIGKILL leaves: all messages up to the last chunk boundary, nothing less."""
    path = tmp_path / 'open.mcap'
    w = BagWriter(path, chunk_size=2048, compression='zstd')
    ch = w.add_topic('/delta/hardware/state', HS, definition=hs_definition)
    at_boundary = 0
    for seq in range(500):
        chunks = w.chunks_written
        w.write(ch, hardware_state_cdr(seq), 1000 + seq)
        if w.chunks_written > chunks:
            at_boundary = seq + 1
    assert 0 < at_boundary < 500
    got = list(BagReader(path).messages())
    assert [m.data for m in got] == [hardware_state_cdr(s) for s in range(at_boundary)]
    assert not w.flush_if_older(60.0)                   # the open chunk is young
    time.sleep(0.02)
    assert w.flush_if_older(0.01)
    assert len(list(BagReader(path).messages())) == 500
    w.close()
    assert BagReader(path).scan().complete


KILLED_WRITER = r"""
import struct, sys, time
sys.path[:0] = [sys.argv[2]]
from delta_bringup.bagfile import BagWriter
w = BagWriter(sys.argv[1], chunk_size=4096)
ch = w.add_topic('/t', 'pkg/msg/Counter', definition='uint64 k\nuint8[] pad\n')
k = 0
while True:
    chunks = w.chunks_written
    w.write(ch, b'\x00\x01\x00\x00' + struct.pack('<QI', k, 64) + bytes(64), 1000 + k)
    k += 1
    if w.chunks_written > chunks:
        print(k, flush=True)       # every message so far is in finished chunks
    if k % 200 == 0:
        time.sleep(0.001)
"""


def test_writer_killed_with_sigkill_loses_at_most_the_open_chunk(tmp_path: Path) -> None:
    path = tmp_path / 'killed.mcap'
    proc = subprocess.Popen([sys.executable, '-c', KILLED_WRITER, str(path),
                             str(ROOT / 'src' / 'delta_bringup')],
                            stdout=subprocess.PIPE, text=True)
    boundaries = []
    assert proc.stdout is not None
    try:
        while len(boundaries) < 30:
            line = proc.stdout.readline()
            assert line, 'the writer died'
            boundaries.append(int(line))
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    # Read the rest through the same buffered stream (communicate() would bypass it).
    boundaries += [int(x) for x in proc.stdout.read().split()]
    proc.stdout.close()
    got = [struct.unpack_from('<Q', m.data, 4)[0] for m in BagReader(path).messages()]
    # A gap-free prefix, ending exactly at a chunk boundary the writer had reached.
    assert got == list(range(len(got)))
    per_chunk = max(b - a for a, b in zip(boundaries, boundaries[1:]))
    assert len(got) >= boundaries[-1], (len(got), boundaries[-3:])
    assert len(got) - boundaries[-1] <= per_chunk
    info = bagfile.bag_info(path)
    assert info.report.truncated and 'lost:' in info.lost_text()


# --- bad input ------------------------------------------------------------------------------
def test_missing_empty_directory_and_non_mcap_files_are_named(tmp_path: Path) -> None:
    with pytest.raises(BagNotFoundError, match='no such file'):
        BagReader(tmp_path / 'missing.mcap')
    with pytest.raises(BagNotFoundError, match='is not a file'):
        BagReader(tmp_path)
    (tmp_path / 'empty.mcap').write_bytes(b'')
    with pytest.raises(NotMcapError, match='is empty'):
        BagReader(tmp_path / 'empty.mcap')
    (tmp_path / 'text.mcap').write_text('hello, this is not a bag\n')
    with pytest.raises(NotMcapError, match='not an MCAP file'):
        BagReader(tmp_path / 'text.mcap')
    (tmp_path / 'half.mcap').write_bytes(b'\x89MCA')
    with pytest.raises(NotMcapError, match='ends inside the MCAP magic'):
        BagReader(tmp_path / 'half.mcap')


def test_info_command_exit_codes_and_messages(tmp_path: Path, hs_definition: str,
                                              capsys: pytest.CaptureFixture) -> None:
    good = tmp_path / 'good.mcap'
    write_bag(good, hs_definition, n=300)
    assert bagfile.info_main([str(good)]) == 0
    out = capsys.readouterr().out
    assert 'complete' in out and '/delta/hardware/state' in out and '0 missing' in out
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(good.read_bytes()[:good.stat().st_size // 2])
    assert bagfile.info_main([str(cut)]) == bagfile.EXIT_INCOMPLETE
    captured = capsys.readouterr()
    assert 'INCOMPLETE' in captured.out and 'recovered:' in captured.out
    assert 'lost:' in captured.out and 'incomplete' in captured.err
    (tmp_path / 'text.mcap').write_text('not a bag')
    for bad, message in [(tmp_path / 'nope.mcap', 'no such file'),
                         (tmp_path / 'text.mcap', 'not an MCAP file')]:
        assert bagfile.info_main([str(bad)]) == 1
        assert message in capsys.readouterr().err
    assert bagfile.bag_main(['frobnicate']) == 2
    assert "unknown subcommand 'frobnicate'" in capsys.readouterr().err


def test_writer_never_overwrites_unless_asked(tmp_path: Path, hs_definition: str) -> None:
    path = tmp_path / 'exists.mcap'
    path.write_bytes(b'precious')
    with pytest.raises(BagExistsError, match='exists; not overwriting it'):
        BagWriter(path)
    assert path.read_bytes() == b'precious'
    with BagWriter(path, overwrite=True) as w:
        w.write(w.add_topic('/t', HS, definition=hs_definition), hardware_state_cdr(1), 5)
    assert [m.data for m in BagReader(path).messages()] == [hardware_state_cdr(1)]
    with pytest.raises(BagError, match='is a directory'):
        BagWriter(tmp_path)
    with pytest.raises(BagError, match='does not exist'):
        BagWriter(tmp_path / 'no' / 'such' / 'dir.mcap')
    with pytest.raises(BagError, match="unknown compression 'gzip'"):
        BagWriter(tmp_path / 'x.mcap', compression='gzip')
    with pytest.raises(BagError, match='chunk size'):
        BagWriter(tmp_path / 'y.mcap', chunk_size=10)
    assert not (tmp_path / 'x.mcap').exists() and not (tmp_path / 'y.mcap').exists()


# --- sequence numbers and QoS ---------------------------------------------------------------
def test_seq_tracker_counts_gaps_repeats_and_late_samples() -> None:
    t = SeqTracker()
    skipped = [t.add(s) for s in [5, 6, 7, 9, 10, 10, 8, 14]]
    assert skipped == [0, 0, 0, 1, 0, 0, 0, 3]
    assert (t.first, t.highest, t.count, t.missing, t.duplicates_or_late) == (5, 14, 8, 4, 2)
    assert t.gaps == [(7, 9), (10, 14)] and t.span == 10
    assert '4 missing' in t.summary() and '7->9' in t.summary()


def test_seq_reader_fast_path_agrees_with_the_decoder(hs_definition: str) -> None:
    read = bagfile.seq_reader(HS, hs_definition)
    assert read is not None
    for seq in (0, 1, 2**40 + 3):
        assert read(hardware_state_cdr(seq)) == seq
        assert read(hardware_state_cdr(seq, big_endian=True)) == seq
    # seq not first: decoded; no seq at all: None.
    later = bagfile.seq_reader('p/msg/Later', 'uint32 a\nuint64 seq\n')
    assert later is not None
    assert later(b'\x00\x01\x00\x00' + struct.pack('<I4xQ', 9, 77)) == 77
    assert bagfile.seq_reader('p/msg/NoSeq', 'uint64 sequence\nint32 SEQ = 1\n') is None


def test_qos_profiles_round_trip_and_the_adaptation_rule() -> None:
    offers = [QosOffer(depth=0, reliability=bagfile.BEST_EFFORT, durability=bagfile.VOLATILE,
                       deadline_ns=2**63 - 1, lifespan_ns=1_500_000_000),
              QosOffer(reliability=bagfile.RELIABLE, durability=bagfile.TRANSIENT_LOCAL)]
    text = bagfile.qos_profiles_yaml(offers)
    assert 'reliability: 2' in text and 'sec: 9223372036\n    nsec: 854775807' in text
    assert bagfile.parse_qos_profiles(text) == offers
    assert bagfile.adapt_to_offers(offers) == (bagfile.BEST_EFFORT, bagfile.VOLATILE)
    assert bagfile.adapt_to_offers(offers[1:]) == (bagfile.RELIABLE, bagfile.TRANSIENT_LOCAL)
    strings = ('- history: keep_last\n  depth: 5\n  reliability: best_effort\n'
               '  durability: transient_local\n  liveliness: automatic\n')
    parsed = bagfile.parse_qos_profiles(strings)
    assert parsed[0].reliability == bagfile.BEST_EFFORT and parsed[0].history == 1
    assert parsed[0].durability == bagfile.TRANSIENT_LOCAL
    assert bagfile.parse_qos_profiles('') == [] and bagfile.parse_qos_profiles(': [') == []


# --- the committed bag ----------------------------------------------------------------------
def test_committed_bag_holds_the_hold_gain_step_and_move() -> None:
    assert COMMITTED.is_file() and COMMITTED.stat().st_size <= 2_000_000
    info = bagfile.bag_info(COMMITTED)
    assert info.report.complete and info.problems() == []
    state = info.topics['/delta/hardware/state']
    assert state.seq is not None and state.count > 1000
    assert state.seq.missing == 0 and state.count == state.seq.span
    assert info.topics['/delta/gains'].count == 1 and info.topics['/delta/trajectory'].count == 1
    kp, z, traj = [], [], set()
    with open(COMMITTED, 'rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, _, _, m in reader.iter_decoded_messages(topics=['/delta/controller/state']):
            kp.append(m.gains.kp[2])
            z.append(m.z[2])
            traj.add(m.trajectory_id)
    assert kp[0] == 400.0 and kp[-1] == 900.0
    # Held at the start (0, 0, 0.45) m, then 30 mm down.
    assert abs(z[0] - 0.45) < 1e-3 and abs(z[-1] - 0.48) < 1e-3
    assert 'down_30mm' in traj
