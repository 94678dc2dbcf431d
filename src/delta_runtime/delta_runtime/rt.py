"""The 1.1 kHz loop's DDS path in C (csrc/delta_rt.c), with CDR codecs of its two messages.

rclpy's own path (an executor, or a Python wait-set loop converting message objects on
every take and publish) was measured on these 2-core machines at about 420 us of round
trip (p50) and 94-95 % of answers within one sample period, before any work was done; the
same ping-pong through this module answered 97-98 % within the period (README, "Loop
timing"). The C library waits, takes and publishes serialized messages through rcl on the
very subscriptions and publishers rclpy created, so topics, types and QoS do not change.

The two loop messages are fixed-size, so their CDR (XCDR1, little endian, 4-byte
encapsulation header) is a fixed byte layout, built from one table of their fields
(STATE_FIELDS, COMMAND_FIELDS): STATE_DTYPE and COMMAND_DTYPE as numpy structured types,
STATE_STRUCT and COMMAND_STRUCT as struct formats, body_index for the compiled loop. The
tests check them against rclpy's serialization; the C library's own constants are checked
against them when it is loaded (check_c_layout).
"""

from __future__ import annotations

import ctypes
import importlib.machinery
import os
from pathlib import Path
import struct
import sys
import threading
from typing import Any, Optional

import numpy as np

CDR_HEADER = 4
"""Bytes of the encapsulation header before a message's body."""

#: The one definition of the two loop messages' fields, in the order of their .msg files:
#: (name, struct code, count). Their CDR layouts (STATE_DTYPE, STATE_STRUCT, COMMAND_DTYPE,
#: COMMAND_STRUCT, the offsets the compiled loop reads, the C library's) are built from it.
STATE_FIELDS: tuple[tuple[str, str, int], ...] = (
    ('seq', 'Q', 1), ('sec', 'i', 1), ('nanosec', 'I', 1), ('servo_angle', 'd', 3),
    ('servo_velocity', 'd', 3), ('servo_torque', 'd', 3), ('finger_position', 'd', 1),
    ('finger_velocity', 'd', 1), ('tactile_force', 'd', 2), ('status', 'I', 1),
    ('missed_commands', 'I', 1))
COMMAND_FIELDS: tuple[tuple[str, str, int], ...] = (
    ('seq', 'Q', 1), ('sec', 'i', 1), ('nanosec', 'I', 1), ('servo_torque', 'd', 3),
    ('finger_velocity', 'd', 1), ('flags', 'I', 1))

_NUMPY = {'Q': '<u8', 'i': '<i4', 'I': '<u4', 'd': '<f8'}


def cdr_layout(fields: tuple[tuple[str, str, int], ...]) -> tuple[np.dtype, struct.Struct]:
    """Return (numpy dtype, struct) of a fixed-size message's XCDR1 little-endian bytes.

    The 4-byte encapsulation header comes first (field 'encapsulation'); each primitive is
    aligned to its size, counted from the start of the body; the size is a whole number
    of 4 bytes, as rmw pads it.
    """
    names, offsets, codes = ['encapsulation'], [0], ['I']
    formats: list[Any] = ['<u4']
    at = 0
    for name, code, count in fields:
        size = struct.calcsize('<' + code)
        pad = -at % size
        at += pad
        codes.append('x' * pad + (f'{count}{code}' if count > 1 else code))
        names.append(name)
        formats.append(_NUMPY[code] if count == 1 else (_NUMPY[code], count))
        offsets.append(CDR_HEADER + at)
        at += size * count
    codes.append('x' * (-at % 4))
    itemsize = CDR_HEADER + at + (-at % 4)
    dtype = np.dtype({'names': names, 'formats': formats, 'offsets': offsets,
                      'itemsize': itemsize})
    packer = struct.Struct('<' + ''.join(codes))
    if packer.size != itemsize:
        raise AssertionError(f'struct of {packer.size} bytes for a dtype of {itemsize}')
    return dtype, packer


def field_offset(dtype: np.dtype, name: str) -> int:
    """Return the byte offset of field `name` of a message's layout (KeyError naming it)."""
    fields = dtype.fields
    if fields is None or name not in fields:
        raise KeyError(f'{name} is not a field of {dtype}')
    return int(fields[name][1])


def body_index(dtype: np.dtype, name: str, size: int) -> int:
    """Return field `name`'s offset in the body (after the header) in units of size bytes."""
    offset = field_offset(dtype, name) - CDR_HEADER
    if offset % size:
        raise ValueError(f'{name} at body byte {offset} is not {size}-aligned')
    return int(offset // size)


#: CDR of delta_msgs/HardwareState (132 bytes), a numpy structured type.
#: STATE_STRUCT: the same bytes as a struct format (cheaper per call than numpy fields):
#: header, seq, sec, nanosec, angle[3], velocity[3], torque[3], finger position and
#: velocity, tactile[2], status, missed commands.
STATE_DTYPE, STATE_STRUCT = cdr_layout(STATE_FIELDS)

#: CDR of delta_msgs/HardwareCommand (56 bytes). COMMAND_STRUCT: header, seq, sec,
#: nanosec, torque[3], finger velocity, flags.
COMMAND_DTYPE, COMMAND_STRUCT = cdr_layout(COMMAND_FIELDS)

#: The encapsulation header of little-endian plain CDR (0x00 0x01 0x00 0x00).
CDR_LE = 0x00000100

#: Byte offset of the uint64 seq in both messages (after the 4-byte header).
SEQ_OFFSET = field_offset(STATE_DTYPE, 'seq')

#: Bytes of seq and stamp at SEQ_OFFSET, the same in both messages: a command echoes them.
ECHO_LEN = field_offset(COMMAND_DTYPE, 'servo_torque') - SEQ_OFFSET

for _name in ('seq', 'sec', 'nanosec'):
    assert field_offset(STATE_DTYPE, _name) == field_offset(COMMAND_DTYPE, _name), _name


class RtError(RuntimeError):
    """The C path failed (the message names the rcl call and rcl's error string)."""


C_LAYOUT = {'seq offset': (0, SEQ_OFFSET), 'echo length': (1, ECHO_LEN),
            'command length': (2, COMMAND_DTYPE.itemsize), 'header': (3, CDR_HEADER)}
"""What delta_rt.c assumes of the layouts: rt_cdr_layout(which) must return the number."""


def check_c_layout(lib: Any) -> None:
    """Raise RtError unless the C library's CDR constants agree with STATE/COMMAND_FIELDS."""
    wrong = [f'{name}: C {lib.rt_cdr_layout(which)}, Python {value}'
             for name, (which, value) in C_LAYOUT.items() if lib.rt_cdr_layout(which) != value]
    if wrong:
        raise RtError("csrc/delta_rt.c disagrees with delta_runtime.rt on the loop messages' "
                      'layout (' + '; '.join(wrong) + '): change both, then rebuild')


def record(dtype: np.dtype) -> np.ndarray:
    """Return a zeroed 1-element structured array of `dtype` with the CDR header set."""
    rec = np.zeros(1, dtype=dtype)
    rec['encapsulation'] = CDR_LE
    return rec


_LIB: Optional[ctypes.CDLL] = None


def _find_library() -> Path:
    """Return the built library: beside this module, else in an installed delta_runtime.

    The second case is a source checkout on sys.path (the tests import src/) with the
    workspace built by colcon into an install prefix on AMENT_PREFIX_PATH.
    """
    names = ['_delta_rt' + s for s in importlib.machinery.EXTENSION_SUFFIXES]
    folders = [Path(__file__).resolve().parent]
    pyver = f'python{sys.version_info.major}.{sys.version_info.minor}'
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix:
            folders.append(Path(prefix) / 'lib' / pyver / 'site-packages' / 'delta_runtime')
    for folder in folders:
        for name in names:
            if (folder / name).exists():
                return folder / name
    raise RtError(f'the C library {names[0]} is neither beside {__file__} nor in an '
                  'installed delta_runtime on AMENT_PREFIX_PATH: build the workspace '
                  '(make setup)')


def library() -> ctypes.CDLL:
    """Load the C library (built next to this module by setup.py) once; RtError if absent."""
    global _LIB
    if _LIB is not None:
        return _LIB
    path = _find_library()
    lib = ctypes.CDLL(str(path))
    vp, sz, i64, u64 = ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int64, ctypes.c_uint64
    sigs: dict[str, tuple[Any, list[Any]]] = {
        'rt_now_ns': (i64, []),
        'rt_channel_create': (vp, [vp, vp, sz, ctypes.c_long, sz, ctypes.c_char_p, sz]),
        'rt_channel_destroy': (None, [vp]),
        'rt_channel_error': (ctypes.c_char_p, [vp]),
        'rt_channel_next': (ctypes.c_long, [vp, vp, sz, i64, i64, ctypes.POINTER(i64)]),
        'rt_channel_start_thread': (ctypes.c_int, [vp, ctypes.c_int]),
        'rt_channel_thread_priority': (ctypes.c_int, [vp]),
        'rt_channel_thread_alive': (ctypes.c_int, [vp]),
        'rt_channel_latest': (sz, [vp, vp, sz, ctypes.POINTER(i64), ctypes.POINTER(u64)]),
        'rt_channel_drain': (sz, [vp, vp, vp, sz]),
        'rt_channel_log_dropped': (u64, [vp]),
        'rt_channel_wait_seq': (ctypes.c_int, [vp, u64, i64]),
        'rt_channel_set_seq_limit': (None, [vp, u64]),
        'rt_channel_ahead': (u64, [vp]),
        'rt_channel_listen': (ctypes.c_int, [vp, vp, vp]),
        'rt_channel_listen_errors': (u64, [vp]),
        'rt_channel_next_listened': (ctypes.c_long, [vp, vp, sz, i64, ctypes.POINTER(i64),
                                                     ctypes.POINTER(u64)]),
        'rt_publish': (ctypes.c_int, [vp, vp, sz, ctypes.c_char_p, sz]),
        'rt_set_thread_fifo': (ctypes.c_int, [ctypes.c_int]),
        'rt_native_create': (vp, [vp, vp, vp, vp, sz, sz]),
        'rt_native_lock': (None, [vp]),
        'rt_native_unlock': (None, [vp]),
        'rt_native_read': (sz, [vp, vp, sz, i64]),
        'rt_native_count': (u64, [vp, ctypes.c_int]),
        'rt_native_error': (ctypes.c_char_p, [vp]),
        'rt_native_destroy': (None, [vp]),
        'rt_clock_create': (vp, [vp, vp, sz, ctypes.c_int, ctypes.c_int, i64, i64, i64, sz]),
        'rt_clock_submit': (ctypes.c_int, [vp, vp, sz]),
        'rt_clock_start': (ctypes.c_int, [vp, ctypes.c_int]),
        'rt_clock_wait_tick': (u64, [vp, u64, i64, vp, sz, ctypes.POINTER(sz),
                                     ctypes.POINTER(u64), vp]),
        'rt_clock_drain': (sz, [vp, vp, vp, sz]),
        'rt_clock_count': (i64, [vp, ctypes.c_int]),
        'rt_clock_error': (None, [vp, ctypes.c_char_p, sz]),
        'rt_clock_stop': (None, [vp]),
        'rt_clock_destroy': (None, [vp]),
        'rt_cdr_layout': (ctypes.c_long, [ctypes.c_int]),
        'rt_stall_probe': (None, [ctypes.c_double, vp, sz, vp, ctypes.POINTER(i64),
                                  ctypes.POINTER(i64)]),
    }
    for name, (res, args) in sigs.items():
        fn = getattr(lib, name)
        fn.restype = res
        fn.argtypes = args
    check_c_layout(lib)
    _LIB = lib
    return lib


def now_ns() -> int:
    """CLOCK_MONOTONIC in ns (the clock of every arrival stamp; = time.monotonic_ns())."""
    return int(library().rt_now_ns())


def set_thread_fifo(priority: int) -> int:
    """SCHED_FIFO at `priority` for the calling thread (0: SCHED_OTHER); return 0 or errno."""
    return int(library().rt_set_thread_fifo(int(priority)))


def _drain_log(drain: Any, handle: int, seqs: np.ndarray,
               times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Empty a C (seq, ns) log through `drain` in batches of the buffers' size."""
    out_seqs, out_times = [], []
    while True:
        n = drain(handle, seqs.ctypes.data, times.ctypes.data, seqs.size)
        out_seqs.append(seqs[:n].copy())
        out_times.append(times[:n].copy())
        if n < seqs.size:
            break
    return np.concatenate(out_seqs), np.concatenate(out_times)


class Channel:
    """One rclpy subscription read by C: in the calling thread (`next`) or a C thread."""

    def __init__(self, node: Any, subscription: Any, dtype: np.dtype,
                 log_slots: int = 1 << 16) -> None:
        lib = library()
        self._lib = lib
        self.dtype = dtype
        self._buf = np.zeros(max(256, dtype.itemsize), dtype=np.uint8)
        self.buffer = self._buf[:dtype.itemsize]
        """The bytes of the last message read (for struct.unpack_from)."""
        self.view = self.buffer.view(dtype)
        """The last message read (a 1-element structured array over the buffer)."""
        self._arrival = ctypes.c_int64(0)
        self._count = ctypes.c_uint64(0)
        self._node = node
        self._subscription = subscription
        err = ctypes.create_string_buffer(1200)
        with node.context.handle, subscription.handle:
            handle = lib.rt_channel_create(node.context.handle.pointer,
                                           subscription.handle.pointer, self._buf.size,
                                           SEQ_OFFSET, log_slots, err, len(err))
        if not handle:
            raise RtError(f'channel on {subscription.topic_name}: {err.value.decode()}')
        self._handle: Optional[int] = handle
        self._seqs = np.zeros(4096, dtype=np.uint64)
        self._times = np.zeros(4096, dtype=np.int64)

    def _h(self) -> int:
        if self._handle is None:
            raise RtError('channel closed')
        return self._handle

    def next(self, timeout_s: float, spin_s: float = 0.0) -> int:
        """Wait up to timeout_s (the GIL released) for a message into `view`.

        Return its arrival time (CLOCK_MONOTONIC ns), or 0 on timeout. RtError on an rcl
        error or a message of the wrong size (it is dropped).
        """
        n = self._lib.rt_channel_next(self._h(), self._buf.ctypes.data, self._buf.size,
                                      int(timeout_s * 1e9), int(spin_s * 1e9),
                                      ctypes.byref(self._arrival))
        if n == 0:
            return 0
        if n < 0 or n != self.dtype.itemsize:
            raise RtError(self._describe(n))
        return int(self._arrival.value)

    def _describe(self, n: int) -> str:
        if n == -2 or n > 0:
            return (f'{self._subscription.topic_name}: message of {n if n > 0 else "> 256"} '
                    f'bytes, expected {self.dtype.itemsize}')
        return f'{self._subscription.topic_name}: {self._lib.rt_channel_error(self._h()).decode()}'

    def listen(self, handler: Optional[Any] = None, user: Optional[int] = None) -> None:
        """Take every message in the middleware's receive thread from now on.

        rcl's on-new-message callback (run by Fast DDS's listener thread as the message is
        delivered) takes, stamps and keeps it (see `latest`, `drain`, `wait_seq`,
        `next_listened`): one thread wake-up fewer than `start_thread`. `handler`, a
        HANDLER ctypes function kept alive by the caller (or a C function of that type),
        is then called on that thread with (user, buffer, length, arrival ns); it must be
        short and must not block. Python handlers call keep_thread_state() first.
        """
        fn = ctypes.cast(handler, ctypes.c_void_p) if handler is not None else None
        if self._lib.rt_channel_listen(self._h(), fn, user) != 0:
            raise RtError(self._lib.rt_channel_error(self._h()).decode())

    @property
    def listen_errors(self) -> int:
        """Count the rcl errors the listener met (each dropped a message)."""
        return int(self._lib.rt_channel_listen_errors(self._h()))

    def next_listened(self, timeout_s: float) -> int:
        """Wait (GIL released; listener mode) for a message newer than the last returned.

        Copy the newest into `view` (older ones not yet returned are skipped) and return
        its arrival time (CLOCK_MONOTONIC ns), or 0 on timeout.
        """
        n = self._lib.rt_channel_next_listened(self._h(), self._buf.ctypes.data,
                                               self._buf.size, int(timeout_s * 1e9),
                                               ctypes.byref(self._arrival),
                                               ctypes.byref(self._count))
        if n == 0:
            return 0
        if n != self.dtype.itemsize:
            raise RtError(self._describe(int(n)))
        return int(self._arrival.value)

    def start_thread(self, fifo_priority: int = 0) -> None:
        """Take every message in a C thread from now on (see `latest`, `drain`, `wait_seq`)."""
        if self._lib.rt_channel_start_thread(self._h(), int(fifo_priority)) != 0:
            raise RtError(self._lib.rt_channel_error(self._h()).decode())

    @property
    def thread_priority(self) -> int:
        """SCHED_FIFO priority of the C thread, 0 none, -errno if the kernel refused it."""
        return int(self._lib.rt_channel_thread_priority(self._h()))

    @property
    def thread_alive(self) -> bool:
        """Whether the C thread runs (False after an rcl error: see `error`)."""
        return bool(self._lib.rt_channel_thread_alive(self._h()))

    @property
    def error(self) -> str:
        """The last rcl error of this channel ('' if none)."""
        return self._lib.rt_channel_error(self._h()).decode()

    def latest(self) -> tuple[int, int]:
        """Copy the newest message into `view`; return (arrival ns, messages so far).

        (0, 0) when nothing has arrived; a message of the wrong size is never stored.
        """
        n = self._lib.rt_channel_latest(self._h(), self._buf.ctypes.data, self._buf.size,
                                        ctypes.byref(self._arrival), ctypes.byref(self._count))
        if n == 0:
            return 0, int(self._count.value)
        if n != self.dtype.itemsize:
            raise RtError(self._describe(int(n)))
        return int(self._arrival.value), int(self._count.value)

    def drain(self) -> tuple[np.ndarray, np.ndarray]:
        """Return the (seq, arrival ns) of every message since the last drain."""
        return _drain_log(self._lib.rt_channel_drain, self._h(), self._seqs, self._times)

    @property
    def log_dropped(self) -> int:
        """Arrivals the log overwrote before a drain."""
        return int(self._lib.rt_channel_log_dropped(self._h()))

    def set_seq_limit(self, limit: int) -> None:
        """Let no message with seq beyond `limit` become the newest (the sample published).

        A clock sets it at each tick itself; a Python clock sets it before each publish.
        """
        self._lib.rt_channel_set_seq_limit(self._h(), int(limit))

    @property
    def ahead(self) -> int:
        """Messages dropped for a seq beyond the limit (echoing no sample published)."""
        return int(self._lib.rt_channel_ahead(self._h()))

    def wait_seq(self, want: int, timeout_s: float) -> bool:
        """Wait (GIL released) until the newest message has seq == want (C thread mode).

        A later seq echoes no sample published yet and does not count.
        """
        return bool(self._lib.rt_channel_wait_seq(self._h(), int(want), int(timeout_s * 1e9)))

    def close(self) -> None:
        """Stop the C thread (within 20 ms) and free the channel; idempotent."""
        if self._handle is not None:
            handle, self._handle = self._handle, None
            self._lib.rt_channel_destroy(handle)


#: The C type of a listener handler: (user, buffer, length, arrival ns) -> None.
HANDLER = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.POINTER(ctypes.c_uint8),
                           ctypes.c_size_t, ctypes.c_int64)


_KEPT: set[int] = set()


def keep_thread_state() -> None:
    """Call first thing in a HANDLER: keep this foreign thread's Python state between calls.

    ctypes gives a C thread that calls into Python a new thread state on every call and
    deletes it on return (PyGILState_Ensure/Release); in Python 3.11 that includes mapping
    and unmapping the frame stack, tens of microseconds per message. One extra
    PyGILState_Ensure, never released, keeps the state (and its frame stack) for the life
    of the thread; ctypes' own Release still hands the GIL back after each call. The
    thread is the middleware's receive thread, which outlives no channel of ours.
    """
    ident = threading.get_ident()
    if ident not in _KEPT:
        _KEPT.add(ident)
        if ident != threading.main_thread().ident:     # a Python thread keeps its own
            ctypes.pythonapi.PyGILState_Ensure()


class RawPublisher:
    """Publish CDR bytes (a structured record) on an rclpy publisher, through rcl."""

    def __init__(self, publisher: Any) -> None:
        self._lib = library()
        self._publisher = publisher
        self._err = ctypes.create_string_buffer(1200)

    def publish(self, rec: np.ndarray) -> None:
        """Publish the record's bytes; RtError naming the topic on failure."""
        with self._publisher.handle:
            rc = self._lib.rt_publish(self._publisher.handle.pointer, rec.ctypes.data,
                                      rec.nbytes, self._err, len(self._err))
        if rc != 0:
            raise RtError(f'{self._publisher.topic_name}: {self._err.value.decode()}')


class NativeListener:
    """A compiled step answering a channel in the middleware's thread (delta_rt.c rt_native).

    `step` is the address of a C function int64 (*)(void *table, const uint8_t *in,
    size_t len, uint8_t *out) (delta_control.native_loop's cfunc) that writes the answer
    into out and returns its length (<= 0: no answer); the answer is published on
    `publisher`. `record` (float64, kept alive by the caller) is the step's record: when
    its first element is non-zero after a step, a copy (second element: nanoseconds from
    the message's hand-over to the command published) is queued for `read`. The object
    is a context manager for the lock the step runs under: hold it while changing
    anything the step reads.
    """

    def __init__(self, channel: Channel, publisher: Any, step: int, table: int,
                 record: np.ndarray, slots: int = 1024) -> None:
        if record.dtype != np.float64 or not record.flags.c_contiguous:
            raise ValueError('record must be a contiguous float64 array')
        self._lib = library()
        self._channel = channel
        self._publisher = publisher     # its rcl handle must outlive the listener
        self._record = record
        self.record_len = int(record.size)
        with publisher.handle:
            pointer = publisher.handle.pointer
        handle = self._lib.rt_native_create(step, table, pointer, record.ctypes.data,
                                            self.record_len, slots)
        if not handle:
            raise RtError(f'rt_native_create refused (record of {self.record_len} doubles, '
                          f'{slots} slots)')
        self._handle: Optional[int] = handle
        self._out = np.zeros((64, self.record_len))

    def start(self) -> None:
        """Answer every message from now on."""
        self._channel.listen(self._lib.rt_native_handler, self._handle)

    def __enter__(self) -> None:
        self._lib.rt_native_lock(self._handle)     # ctypes releases the GIL while waiting

    def __exit__(self, *exc: object) -> None:
        self._lib.rt_native_unlock(self._handle)

    def read(self, timeout_s: float) -> np.ndarray:
        """Wait up to timeout_s for queued records; return them (k, record_len), oldest first."""
        if self._handle is None:
            return self._out[:0]
        k = self._lib.rt_native_read(self._handle, self._out.ctypes.data, self._out.shape[0],
                                     int(timeout_s * 1e9))
        return self._out[:k]

    def counts(self) -> dict[str, int]:
        """Return the steps run, messages refused, publish errors, records dropped."""
        if self._handle is None:
            return {}
        return {name: int(self._lib.rt_native_count(self._handle, i)) for i, name in
                enumerate(('steps', 'rejected', 'publish_errors', 'records_dropped'))}

    def publish_error(self) -> str:
        """Return the last publish error's text."""
        return self._lib.rt_native_error(self._handle).decode() if self._handle else ''

    def close(self) -> None:
        """Close the channel (no step runs after it), then free; idempotent."""
        self._channel.close()
        if self._handle is not None:
            handle, self._handle = self._handle, None
            self._lib.rt_native_destroy(handle)


STALL_THRESHOLDS_US = (500, 1000, 5000)
"""The gaps stall_probe counts: longer than these, us."""


def stall_probe(seconds: float, cpus: Optional[list[int]] = None) -> list[dict[str, Any]]:
    """Measure the machine's own stalls: one busy thread per CPU for `seconds` (in C).

    Each thread, pinned to its CPU, reads CLOCK_MONOTONIC in a loop and counts the gaps
    between reads longer than STALL_THRESHOLDS_US: time it could not run (the hypervisor
    took the vCPU, an interrupt, another thread). Nothing of ours runs then, so it is the
    floor under any loop on this machine. Returns, per CPU, the counts, the worst gap and
    the fraction of the time lost in gaps longer than the first threshold. Uses every CPU
    for `seconds`.
    """
    lib = library()
    cpus = sorted(os.sched_getaffinity(0)) if cpus is None else cpus
    thresholds = np.array([t * 1000 for t in STALL_THRESHOLDS_US], dtype=np.int64)
    results: list[dict[str, Any]] = [{} for _ in cpus]

    def probe(i: int, cpu: int) -> None:
        os.sched_setaffinity(0, {cpu})            # this thread only (Linux: pid 0)
        counts = np.zeros(len(thresholds), dtype=np.uint64)
        worst, stalled = ctypes.c_int64(0), ctypes.c_int64(0)
        lib.rt_stall_probe(float(seconds), thresholds.ctypes.data, len(thresholds),
                           counts.ctypes.data, ctypes.byref(worst), ctypes.byref(stalled))
        results[i] = {'cpu': cpu, 'seconds': seconds, 'worst_ms': worst.value * 1e-6,
                      'stalled_fraction': stalled.value * 1e-9 / seconds,
                      **{f'gaps_over_{t}us': int(c)
                         for t, c in zip(STALL_THRESHOLDS_US, counts)}}

    threads = [threading.Thread(target=probe, args=(i, cpu), daemon=True)
               for i, cpu in enumerate(cpus)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return results


class Clock:
    """The loop's clock in C (delta_rt.c rt_clock): publishes handed-over samples at its ticks.

    Realtime: a C thread ticks on absolute deadlines `period_s` apart; lockstep: tick k
    goes out as soon as sample k is handed over and the command echoing k-1 has arrived
    on `channel` (or `wait_s` passed), from the thread that completes that pair (the
    channel's, or the owner's in `submit`). At each tick the clock first copies the
    channel's newest message (the command latched at the tick), then publishes the sample
    on `publisher`. The owner waits for each tick (`wait_tick`), reads that command from
    `command` and hands the next sample over (`submit`). `auto_seq`: no owner; every tick
    republishes the one sample with the tick count as its seq (the transport floor).
    `drain` returns each tick's (seq, publish time). The channel and the publisher must
    outlive the clock (`close` first).
    """

    COUNTERS = ('ticks', 'overruns', 'slips', 'lockstep_timeouts', 'publish_errors',
                'log_dropped', 'worst_late_ns', 'running', 'priority', 'waited_for_owner',
                'woke_late')

    def __init__(self, publisher: Any, channel: Optional[Channel], sample: np.dtype,
                 period_s: float, lockstep: bool = False, max_lag_s: float = 0.0,
                 wait_s: float = 0.05, auto_seq: bool = False,
                 log_slots: int = 1 << 16) -> None:
        self._lib = library()
        self._publisher = publisher
        self._channel = channel
        cap = max(256, sample.itemsize, channel.dtype.itemsize if channel else 0)
        with publisher.handle:
            pointer = publisher.handle.pointer
        handle = self._lib.rt_clock_create(
            pointer, channel._h() if channel is not None else None, cap,
            int(lockstep),
            int(auto_seq), int(round(period_s * 1e9)), int(round(max_lag_s * 1e9)),
            int(round(wait_s * 1e9)), log_slots)
        if not handle:
            raise RtError(f'rt_clock_create refused (period {period_s} s, max_lag '
                          f'{max_lag_s} s, wait {wait_s} s, lockstep {lockstep} with '
                          f'channel {channel is not None})')
        self._handle: Optional[int] = handle
        self._cmd = np.zeros(cap, dtype=np.uint8)
        self.command = (self._cmd[:channel.dtype.itemsize].view(channel.dtype)
                        if channel is not None else None)
        """The command latched at the last tick `wait_tick` returned (structured view)."""
        self._cmd_len = ctypes.c_size_t(0)
        self._cmd_count = ctypes.c_uint64(0)
        self._tick = np.zeros(3, dtype=np.int64)     # seq, publish ns, lateness ns
        self.seen = 0
        """Ticks handed out by `wait_tick` so far."""
        self._seqs = np.zeros(4096, dtype=np.uint64)
        self._times = np.zeros(4096, dtype=np.int64)

    def _h(self) -> int:
        if self._handle is None:
            raise RtError('clock closed')
        return self._handle

    def submit(self, rec: np.ndarray) -> bool:
        """Hand over the next sample (a structured record); False if the last is still due."""
        rc = self._lib.rt_clock_submit(self._h(), rec.ctypes.data, rec.nbytes)
        if rc == -2:
            raise RtError(f'sample of {rec.nbytes} bytes: too small or too large')
        return rc == 0

    def start(self, fifo_priority: int = 0) -> None:
        """Start ticking (fifo_priority > 0: the thread under SCHED_FIFO)."""
        if self._lib.rt_clock_start(self._h(), int(fifo_priority)) != 0:
            raise RtError(self.error)

    def wait_tick(self, timeout_s: float) -> Optional[tuple[int, int, int, int, int]]:
        """Wait (GIL released) for the tick after the last one returned.

        Return (seq published, publish ns, lateness ns, command length, command count): the
        command the tick latched is in `command` when its length is the channel's message
        size (length 0: none had arrived; another length: not a message of this type).
        None on timeout or once the clock has stopped. If ticks were missed (an owner too
        slow: only auto_seq clocks tick without it) the newest is returned.
        """
        got = self._lib.rt_clock_wait_tick(self._h(), self.seen, int(timeout_s * 1e9),
                                           self._cmd.ctypes.data, self._cmd.size,
                                           ctypes.byref(self._cmd_len),
                                           ctypes.byref(self._cmd_count),
                                           self._tick.ctypes.data)
        if got == 0:
            return None
        self.seen = int(got)
        t = self._tick
        return (int(t[0]), int(t[1]), int(t[2]), int(self._cmd_len.value),
                int(self._cmd_count.value))

    def drain(self) -> tuple[np.ndarray, np.ndarray]:
        """Return the (seq, publish ns) of every tick since the last drain."""
        return _drain_log(self._lib.rt_clock_drain, self._h(), self._seqs, self._times)

    def counts(self) -> dict[str, int]:
        """Return the clock's counters (COUNTERS; priority: SCHED_FIFO, 0, or -errno).

        Realtime only: `waited_for_owner` ticks whose sample had not been handed over at the
        deadline, `woke_late` ticks whose thread woke more than a period after it.
        """
        return {name: int(self._lib.rt_clock_count(self._h(), i))
                for i, name in enumerate(self.COUNTERS)}

    @property
    def error(self) -> str:
        """The last error's text: a refused start or a publish error ('' if none)."""
        buf = ctypes.create_string_buffer(1200)
        self._lib.rt_clock_error(self._h(), buf, len(buf))
        return buf.value.decode(errors='replace')

    def stop(self) -> None:
        """Stop ticking (returns within about 20 ms); waiters return None."""
        if self._handle is not None:
            self._lib.rt_clock_stop(self._handle)

    def close(self) -> None:
        """Stop and free; idempotent. Call before closing the channel."""
        if self._handle is not None:
            handle, self._handle = self._handle, None
            self._lib.rt_clock_destroy(handle)
