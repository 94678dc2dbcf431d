"""Authentication of the servo-board link: the shared key file, session keys, tags, allow-list.

ROS-free and standard library only. PROTOCOL.md ("Authentication") specifies the frame:
every packet is followed by a 32-byte HMAC-SHA256 tag (RFC 2104 with SHA-256, FIPS 180-4).
HELLO and HELLO_ACK are tagged with the shared key; STATE and COMMAND with a session key
derived from it, the client's hello nonce, the server's session id and the server time of
the hello-ack, so a frame recorded in one handshake does not verify in any other.
"""

import errno
import hmac
import ipaddress
import os
from pathlib import Path
import secrets
import stat
import struct
from typing import Final, Iterable

TAG_SIZE: Final = 32
"""Bytes of the HMAC-SHA256 tag after every packet."""

KEY_SIZE: Final = 32
"""Bytes of a generated key (written as 64 hex digits)."""

KEY_SIZE_MIN: Final = 16
"""Shortest key accepted from a file, bytes."""

DEFAULT_ALLOW: Final = ('127.0.0.0/8',)
"""Client addresses a server accepts by default: this host only."""

_SESSION_LABEL: Final = b'DLTA v4 session key'
_SESSION_INPUT: Final = struct.Struct('<QIq')


class KeyFileError(ValueError):
    """A key file that is missing, readable by others, or holds no usable key."""


def default_key_path() -> Path:
    """Return $ROS_HOME/delta_hw/servo_board.key (ROS_HOME defaults to ~/.ros)."""
    home = os.environ.get('ROS_HOME') or str(Path.home() / '.ros')
    return Path(home) / 'delta_hw' / 'servo_board.key'


def resolve_key_path(path: str | os.PathLike[str] | None) -> Path:
    """Return `path` with ~ expanded, or the default path for None or ''."""
    if path is None or str(path) == '':
        return default_key_path()
    return Path(os.path.expanduser(str(path)))


def load_key(path: str | os.PathLike[str]) -> bytes:
    """Read a key file: hex digits (at least 16 bytes), owner-only permissions.

    Raise KeyFileError naming the file for a missing file, a file that grants any
    permission to its group or others (as ssh refuses a private key; `chmod 600` fixes it),
    or content that is not a key.
    """
    p = Path(path)
    try:
        fd = os.open(p, os.O_RDONLY | getattr(os, 'O_NOFOLLOW', 0))
    except FileNotFoundError:
        raise KeyFileError(f'key file {p} does not exist (the servo-board server and the '
                           'bridge must share one; see PROTOCOL.md, Authentication)') from None
    except OSError as exc:
        raise KeyFileError(f'cannot open key file {p}: {exc.strerror}') from exc
    with os.fdopen(fd, 'rb') as fh:
        info = os.fstat(fh.fileno())
        if not stat.S_ISREG(info.st_mode):
            raise KeyFileError(f'key file {p} is not a regular file')
        mode = stat.S_IMODE(info.st_mode)
        if mode & 0o077:
            raise KeyFileError(f'key file {p} has mode {mode:04o}: its group or others may '
                               f'access it; refused (chmod 600 {p})')
        raw = fh.read(4097)
    text = raw.decode('ascii', errors='replace').strip()
    try:
        key = bytes.fromhex(text)
    except ValueError:
        raise KeyFileError(f'key file {p} does not hold hex digits') from None
    if len(key) < KEY_SIZE_MIN:
        raise KeyFileError(f'key file {p} holds {len(key)} bytes, at least {KEY_SIZE_MIN} '
                           'are needed')
    return key


def create_key(path: str | os.PathLike[str]) -> bytes:
    """Write a new random key to `path` with mode 0600, atomically; refuse to overwrite.

    The key is written to a temporary file that is then linked to `path`, so a reader never
    sees a partial key; FileExistsError when `path` exists (someone else created it).
    """
    p = Path(path)
    p.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    key = secrets.token_bytes(KEY_SIZE)
    tmp = p.with_name(f'.{p.name}.{os.getpid()}.{secrets.token_hex(4)}')
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        with os.fdopen(fd, 'w') as fh:
            fh.write(key.hex() + '\n')
        os.link(tmp, p)
    finally:
        tmp.unlink(missing_ok=True)
    return key


def load_or_create_key(path: str | os.PathLike[str]) -> tuple[bytes, bool]:
    """Return (key, created): read `path`, or create it (0600) when it does not exist.

    Both ends of a simulated link call this with the same default path, so a fresh clone
    runs without a key being provisioned by hand; an existing file is checked as in
    `load_key` (never replaced).
    """
    p = Path(path)
    if not os.path.lexists(p):
        try:
            return create_key(p), True
        except FileExistsError:
            pass        # the other end created it first: read theirs
        except OSError as exc:
            if exc.errno not in (errno.EEXIST,):
                raise KeyFileError(f'cannot create key file {p}: {exc.strerror}') from exc
    return load_key(p), False


def session_key(key: bytes, nonce: int, session: int, server_time_ns: int) -> bytes:
    """Derive the key of one handshake: HMAC-SHA256(key, label | nonce | session | time)."""
    return hmac.digest(key, _SESSION_LABEL + _SESSION_INPUT.pack(nonce, session,
                                                                 server_time_ns), 'sha256')


def tag(key: bytes, body: bytes | bytearray | memoryview) -> bytes:
    """Return the HMAC-SHA256 tag of `body`."""
    return hmac.digest(key, body, 'sha256')


def verify(key: bytes, body: bytes | bytearray | memoryview,
           received: bytes | bytearray | memoryview) -> bool:
    """Return whether `received` is the tag of `body` (a constant-time comparison)."""
    return hmac.compare_digest(hmac.digest(key, body, 'sha256'), received)


class AllowList:
    """IPv4/IPv6 networks whose hosts may talk to a server; membership cached per host."""

    __slots__ = ('networks', '_known')

    def __init__(self, networks: Iterable[str] = DEFAULT_ALLOW) -> None:
        """Parse `networks` ('10.0.0.2', '10.0.0.0/24'); ValueError names a bad entry."""
        parsed = []
        for entry in networks:
            try:
                parsed.append(ipaddress.ip_network(str(entry).strip(), strict=False))
            except ValueError:
                raise ValueError(f'allow-list entry {entry!r} is not an IP address or '
                                 'network') from None
        if not parsed:
            raise ValueError('the allow-list is empty: no client could connect')
        self.networks = tuple(parsed)
        self._known: dict[str, bool] = {}

    def allows(self, host: str) -> bool:
        """Return whether `host` (a textual address) lies in one of the networks."""
        known = self._known.get(host)
        if known is None:
            try:
                address = ipaddress.ip_address(host)
            except ValueError:
                known = False
            else:
                known = any(address in net for net in self.networks)
            if len(self._known) < 4096:
                self._known[host] = known
        return known

    def __str__(self) -> str:
        """Return the networks, comma separated."""
        return ', '.join(str(n) for n in self.networks)
