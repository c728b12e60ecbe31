"""Emulated hosts for the multi-host system tests and ``bench.soak``: Linux network namespaces
and a bridge.

:func:`build` makes one namespace per host, plus one that holds only a bridge, and joins each
host to the bridge with a veth pair: ``eth0`` in the host, ``p-<n>`` on the bridge. Hosts get
addresses in one private /24 and no default route, so nothing a test sends can reach any
address outside the namespaces it made. Every interface is created directly inside its
namespace, and every name carries a tag unique to the test run (the pid and random hex), so
parallel runs never clash. :meth:`Network.delete` removes every namespace it made (the veth
pairs and the bridge go with them); :func:`build` itself deletes what it made if it fails,
and first deletes what a run killed before its teardown left behind (:func:`sweep_stale`).
Only a machine where no namespace can be made at all is a reason to skip
(:class:`NetnsUnavailable`); any later step that fails is an error naming its command
(:class:`NetnsError`), so a bug here fails the multi-host tests instead of skipping them.

Processes run in a host with :meth:`Network.argv`: ``ip netns exec <ns> <command>``, which
execs the command, so the pid a test starts is the pid of the command itself.
"""

from __future__ import annotations

import contextlib
import os
import re
import secrets
import shutil
import subprocess
from collections.abc import Sequence
from dataclasses import dataclass, field

#: the private subnet of the emulated hosts (the bridge has no address)
SUBNET = "10.77.0"
PREFIX_LEN = 24
#: the host side of each veth pair, the same name in every host namespace
HOST_DEV = "eth0"
BRIDGE = "br0"
IP_TIMEOUT_S = 15.0


class NetnsUnavailable(Exception):
    """Namespaces cannot be made here at all (not root, no ``ip``, ``ip netns add`` refused):
    the one reason a multi-host test may skip."""


class NetnsError(RuntimeError):
    """A step after the first namespace was made failed (a veth pair, the bridge, an address):
    a bug here or in the machine's set-up, which fails the test, naming the command."""


def unavailable_reason() -> str | None:
    """Why this machine cannot run namespace tests at all, or None if it may."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "no `ip` binary (iproute2) on the PATH"
    return None


def ip(*args: str) -> subprocess.CompletedProcess[str]:
    """``ip ARGS``; raises :class:`subprocess.CalledProcessError` (with its stderr) on failure."""
    return subprocess.run(
        ["ip", *args], capture_output=True, text=True, timeout=IP_TIMEOUT_S, check=True
    )


def _why(err: BaseException) -> str:
    if isinstance(err, subprocess.CalledProcessError):
        cmd = " ".join(str(a) for a in err.cmd)
        return f"`{cmd}` failed ({err.returncode}): {(err.stderr or '').strip()}"
    return str(err)


@dataclass(frozen=True)
class Host:
    """One emulated host: its role name, its namespace and its address on the bridge."""

    name: str
    ns: str
    addr: str
    port: str  # the bridge-side end of its veth pair (in the bridge's namespace)
    dev: str = HOST_DEV


@dataclass
class Network:
    tag: str
    bridge_ns: str
    hosts: dict[str, Host] = field(default_factory=dict)
    made: list[str] = field(default_factory=list)  # namespaces created, in order

    def __getitem__(self, name: str) -> Host:
        return self.hosts[name]

    @property
    def namespaces(self) -> list[str]:
        return list(self.made)

    def argv(self, host: str, command: Sequence[str]) -> list[str]:
        """The command line that runs ``command`` inside ``host``'s namespace."""
        return ["ip", "netns", "exec", self.hosts[host].ns, *command]

    def link_down(self, host: str) -> None:
        """Take ``host``'s only interface down, inside its namespace: it is cut off."""
        h = self.hosts[host]
        ip("-n", h.ns, "link", "set", h.dev, "down")

    def link_up(self, host: str) -> None:
        """Bring ``host``'s interface back up (its address and route come back with it)."""
        h = self.hosts[host]
        ip("-n", h.ns, "link", "set", h.dev, "up")

    def host_of(self, pid: int) -> str | None:
        """The host whose namespace process ``pid`` is in now (``ip netns identify``), or None
        (another namespace, or the process is gone)."""
        try:
            ns = ip("netns", "identify", str(pid)).stdout.strip()
        except (subprocess.CalledProcessError, subprocess.TimeoutExpired):
            return None
        return next((h.name for h in self.hosts.values() if h.ns == ns), None)

    def pids(self) -> dict[str, list[int]]:
        """The processes in each namespace now (``ip netns pids``); empty lists are left out."""
        found: dict[str, list[int]] = {}
        for ns in self.made:
            try:
                out = ip("netns", "pids", ns).stdout
            except (subprocess.CalledProcessError, subprocess.TimeoutExpired):
                continue
            pids = sorted(int(p) for p in out.split())
            if pids:
                found[ns] = pids
        return found

    def delete(self) -> list[str]:
        """Delete every namespace made here; returns those that would not go (with why)."""
        failed = []
        for ns in reversed(self.made):
            try:
                ip("netns", "delete", ns)
            except (subprocess.CalledProcessError, subprocess.TimeoutExpired) as err:
                failed.append(f"{ns}: {_why(err)}")
        self.made.clear()
        return failed


def existing() -> set[str]:
    """The names of the network namespaces that exist now."""
    out = ip("netns", "list").stdout
    return {line.split()[0] for line in out.splitlines() if line.strip()}


#: the namespaces a run makes: ``fleet-t<pid of the process that made them>-<hex>-<host>``
_OWNED = re.compile(r"^fleet-t(\d+)-[0-9a-f]+-")


def sweep_stale() -> list[str]:
    """Delete the namespaces an earlier run left behind: named by :func:`build`, made by a
    process that no longer exists (a test killed before its teardown), with no process in
    them. Those of a live process (a parallel run) are never touched. Returns the names
    deleted."""
    gone: list[str] = []
    for ns in sorted(existing()):
        m = _OWNED.match(ns)
        if m is None or _alive(int(m.group(1))):
            continue
        try:
            if ip("netns", "pids", ns).stdout.split():
                continue
            ip("netns", "delete", ns)
        except (subprocess.CalledProcessError, subprocess.TimeoutExpired):
            continue
        gone.append(ns)
    return gone


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def build(names: Sequence[str], tag: str | None = None) -> Network:
    """Namespaces for ``names`` (hosts get ``SUBNET.1``, ``.2``, ... in that order) and the
    bridge between them. Raises :class:`NetnsUnavailable` when no namespace can be made
    here, and :class:`NetnsError` naming the command when a later step fails (after deleting
    whatever it had made, in both cases)."""
    why = unavailable_reason()
    if why:
        raise NetnsUnavailable(why)
    with contextlib.suppress(subprocess.CalledProcessError, subprocess.TimeoutExpired, OSError):
        sweep_stale()
    tag = tag or f"t{os.getpid()}-{secrets.token_hex(2)}"
    net = Network(tag=tag, bridge_ns=f"fleet-{tag}-bridge")

    def add_ns(ns: str, *, first: bool = False) -> None:
        try:
            ip("netns", "add", ns)
        except (subprocess.CalledProcessError, subprocess.TimeoutExpired, OSError) as err:
            if first:  # namespaces cannot be made here at all: the one reason to skip
                raise NetnsUnavailable(f"cannot create a network namespace: {_why(err)}") from None
            raise
        net.made.append(ns)
        ip("-n", ns, "link", "set", "lo", "up")

    try:
        add_ns(net.bridge_ns, first=True)
        ip("-n", net.bridge_ns, "link", "add", BRIDGE, "type", "bridge")
        ip("-n", net.bridge_ns, "link", "set", BRIDGE, "up")
        for n, name in enumerate(names, start=1):
            host = Host(name=name, ns=f"fleet-{tag}-{name}", addr=f"{SUBNET}.{n}", port=f"p-{n}")
            add_ns(host.ns)
            # both ends made inside their namespaces: no name ever exists in the caller's
            ip(
                "link", "add", "name", host.dev, "netns", host.ns, "type", "veth",
                "peer", "name", host.port, "netns", net.bridge_ns,
            )  # fmt: skip
            ip("-n", net.bridge_ns, "link", "set", host.port, "master", BRIDGE)
            ip("-n", net.bridge_ns, "link", "set", host.port, "up")
            ip("-n", host.ns, "addr", "add", f"{host.addr}/{PREFIX_LEN}", "dev", host.dev)
            ip("-n", host.ns, "link", "set", host.dev, "up")
            net.hosts[name] = host
    except BaseException as err:
        left = net.delete()
        if isinstance(err, NetnsUnavailable):
            raise
        if isinstance(err, subprocess.CalledProcessError | subprocess.TimeoutExpired | OSError):
            gone = f"; and these would not go: {left}" if left else ""
            raise NetnsError(f"building the emulated network: {_why(err)}{gone}") from None
        raise
    return net
