"""Two network namespaces joined by a veth pair: two 'hosts' on one machine (needs root).

`NamespacePair` creates namespaces ``dth<pid>n<k>a`` and ``...b`` (the creating process's
PID in the name, so a leftover of a dead run is recognised as such), a veth pair with
one end in each and the addresses of a private /30, and brings loopback and the veth up
in both. It always removes them: `close` (called from a ``with`` block's exit), an
atexit hook, and, in `delta twohost`, SIGINT/SIGTERM handlers that turn the signal into
an exception so the ``finally`` runs. At creation, namespaces of the prefix whose
creator is dead are removed first (`remove_stale`), with any process still inside them
(those were started by a run of this module).

ROS-free: only `ip` (iproute2) is called. Traffic goes only to the pair's own addresses
and loopback inside each namespace: the namespaces have no route anywhere else.
"""

from __future__ import annotations

import atexit
from dataclasses import dataclass, field
import ipaddress
import itertools
import os
import re
import signal
import subprocess
import time
from typing import Optional, Sequence

PREFIX = 'dth'
"""Prefix of every namespace and interface this module creates ('delta two hosts')."""

DEFAULT_SUBNET = '10.213.0.0/30'
"""Private /30: host A gets .1, host B .2 (RFC 1918 space, never routed out)."""

_NAME = re.compile(rf'^{PREFIX}(\d+)n(\d+)[ab]$')
_counter = itertools.count()


class NamespaceError(RuntimeError):
    """A namespace or link could not be created, changed or removed; the message says why."""


def ip(*args: str, netns: Optional[str] = None, check: bool = True,
       timeout: float = 10.0) -> subprocess.CompletedProcess:
    """Run `ip [-n NETNS] ARGS`; raise NamespaceError with its stderr when it fails."""
    argv = ['ip'] + (['-n', netns] if netns else []) + list(args)
    try:
        done = subprocess.run(argv, capture_output=True, text=True, timeout=timeout)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise NamespaceError(f'{" ".join(argv)}: {exc}') from exc
    if check and done.returncode != 0:
        raise NamespaceError(f'{" ".join(argv)} failed ({done.returncode}): '
                             f'{done.stderr.strip()}')
    return done


def list_namespaces() -> list[str]:
    """Return the names of the network namespaces (`ip netns list`)."""
    out = ip('netns', 'list').stdout
    return [line.split()[0] for line in out.splitlines() if line.strip()]


def namespace_pids(name: str) -> list[int]:
    """Return the PIDs of the processes running in namespace `name`."""
    out = ip('netns', 'pids', name, check=False).stdout
    return [int(p) for p in out.split() if p.isdigit()]


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def kill_pids(pids: Sequence[int], grace_s: float = 2.0) -> None:
    """SIGTERM each PID, then SIGKILL the ones still alive after grace_s."""
    for pid in pids:
        try:
            os.kill(pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
    deadline = time.monotonic() + grace_s
    while time.monotonic() < deadline and any(_pid_alive(p) for p in pids):
        time.sleep(0.05)
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def remove_namespace(name: str) -> None:
    """Stop what runs in namespace `name` (by PID), then delete it (its veth end goes too)."""
    pids = namespace_pids(name)
    if pids:
        kill_pids(pids)
    done = ip('netns', 'del', name, check=False)
    if done.returncode != 0 and name in list_namespaces():
        raise NamespaceError(f'cannot remove namespace {name}: {done.stderr.strip()}')


def remove_stale() -> list[str]:
    """Remove this module's namespaces whose creating process is dead; return their names."""
    removed = []
    for name in list_namespaces():
        match = _NAME.match(name)
        if match is None:
            continue
        pid = int(match.group(1))
        if pid != os.getpid() and not _pid_alive(pid):
            remove_namespace(name)
            removed.append(name)
    return removed


def can_create_namespaces() -> tuple[bool, str]:
    """Return (True, '') if this process may create namespaces, else (False, why)."""
    if os.geteuid() != 0:
        return False, 'network namespaces need root (or CAP_NET_ADMIN and CAP_SYS_ADMIN)'
    try:
        ip('netns', 'list')
    except NamespaceError as exc:
        return False, f'`ip netns` does not work here: {exc}'
    return True, ''


@dataclass
class NamespacePair:
    """Two namespaces (host A and host B) and a veth pair between them."""

    subnet: str = DEFAULT_SUBNET
    run: int = field(default_factory=lambda: next(_counter))
    created: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        net = ipaddress.ip_network(self.subnet)
        hosts = list(net.hosts())
        if len(hosts) < 2:
            raise ValueError(f'subnet {self.subnet} has fewer than two host addresses')
        self.prefixlen = net.prefixlen
        self.addr_a, self.addr_b = str(hosts[0]), str(hosts[1])
        base = f'{PREFIX}{os.getpid()}n{self.run}'
        if len(base) + 1 > 15:
            raise ValueError(f'interface name {base}a is longer than 15 characters')
        self.ns_a, self.ns_b = base + 'a', base + 'b'
        # The veth ends carry the namespace names (each lives in its own namespace).
        self.dev_a, self.dev_b = self.ns_a, self.ns_b

    def create(self) -> 'NamespacePair':
        """Create both namespaces and the link; on any failure remove what was made."""
        remove_stale()
        atexit.register(self.close)
        try:
            for ns in (self.ns_a, self.ns_b):
                ip('netns', 'add', ns)
                self.created.append(ns)
                ip('link', 'set', 'lo', 'up', netns=ns)
            ip('link', 'add', self.dev_a, 'netns', self.ns_a, 'type', 'veth',
               'peer', 'name', self.dev_b, 'netns', self.ns_b)
            for ns, dev, addr in ((self.ns_a, self.dev_a, self.addr_a),
                                  (self.ns_b, self.dev_b, self.addr_b)):
                ip('addr', 'add', f'{addr}/{self.prefixlen}', 'dev', dev, netns=ns)
                ip('link', 'set', dev, 'up', netns=ns)
                # Multicast (DDS's default discovery) leaves through the veth: no other route.
                ip('route', 'add', '224.0.0.0/4', 'dev', dev, netns=ns)
            # Static neighbours, as on a point-to-point cable: after a cut, the first ARP
            # request can go out before the far end has its carrier back, and the kernel
            # asks again only 1 s later (measured: a 50 ms cut then cost 1.08 s).
            for host in ('a', 'b'):
                self._static_neighbour(host)
        except BaseException:
            self.close()
            raise
        return self

    def _static_neighbour(self, host: str) -> None:
        """Make the other host's address a permanent neighbour entry on host's veth."""
        ns, dev, peer, peer_ns, peer_dev = (
            (self.ns_a, self.dev_a, self.addr_b, self.ns_b, self.dev_b) if host == 'a'
            else (self.ns_b, self.dev_b, self.addr_a, self.ns_a, self.dev_a))
        ip('neigh', 'replace', peer, 'lladdr', self.mac(peer_ns, peer_dev), 'dev', dev,
           'nud', 'permanent', netns=ns)

    @staticmethod
    def mac(netns: str, dev: str) -> str:
        """Return the MAC address of `dev` in namespace `netns`."""
        out = ip('-o', 'link', 'show', dev, netns=netns).stdout
        match = re.search(r'link/ether ([0-9a-f:]{17})', out)
        if match is None:
            raise NamespaceError(f'no MAC address for {dev} in {netns}: {out.strip()}')
        return match.group(1)

    def exec_prefix(self, host: str) -> list[str]:
        """Return the command prefix that runs a program on host 'a' or 'b'."""
        return ['ip', 'netns', 'exec', self._ns(host)]

    def _ns(self, host: str) -> str:
        if host not in ('a', 'b'):
            raise ValueError(f"host must be 'a' or 'b', got {host!r}")
        return self.ns_a if host == 'a' else self.ns_b

    def address(self, host: str) -> str:
        """Return the veth address of host 'a' or 'b'."""
        self._ns(host)
        return self.addr_a if host == 'a' else self.addr_b

    def set_link(self, host: str, up: bool) -> None:
        """Bring host's end of the veth up or down (down on either end cuts the link)."""
        ns = self._ns(host)
        ip('link', 'set', self.dev_a if host == 'a' else self.dev_b, 'up' if up else 'down',
           netns=ns)
        if up:  # a link brought down loses its routes and neighbours: put them back
            ip('route', 'replace', '224.0.0.0/4', 'dev',
               self.dev_a if host == 'a' else self.dev_b, netns=ns)
            self._static_neighbour(host)

    def link_state(self, host: str) -> str:
        """Return 'UP' or 'DOWN' as `ip link` shows host's end of the veth."""
        dev = self.dev_a if host == 'a' else self.dev_b
        out = ip('-o', 'link', 'show', dev, netns=self._ns(host)).stdout
        return 'UP' if ',UP' in out or '<UP' in out else 'DOWN'

    def close(self) -> None:
        """Remove both namespaces (and so the veth pair); safe to call more than once."""
        errors = []
        for ns in list(reversed(self.created)):
            try:
                remove_namespace(ns)
            except NamespaceError as exc:
                errors.append(str(exc))
            else:
                self.created.remove(ns)
        try:
            atexit.unregister(self.close)
        except Exception:  # noqa: BLE001 (interpreter shutting down)
            pass
        if errors:
            raise NamespaceError('; '.join(errors))

    def __enter__(self) -> 'NamespacePair':
        return self.create()

    def __exit__(self, *exc: object) -> None:
        self.close()


class SignalsAsExceptions:
    """While active, SIGINT and SIGTERM raise KeyboardInterrupt, so ``finally`` blocks run."""

    def __init__(self) -> None:
        self._previous: dict[int, object] = {}

    def __enter__(self) -> 'SignalsAsExceptions':
        def raise_interrupt(signum: int, frame: object) -> None:
            raise KeyboardInterrupt(signal.Signals(signum).name)

        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, raise_interrupt)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)  # type: ignore[arg-type]
