"""Identities: who each process of a networked run is, its credentials, and the Zenoh
settings of a session that proves it.

Every process of a networked run is one of the roles ``world``, ``supervisor``, ``launcher``
(``fleet up``'s observer), ``router`` (``fleet router``) or ``agent-<i>``. A role proves who it
is twice over, to the node it connects to (the *hub*: the world, or a router):

* by a certificate (mutual TLS): its common name is the role, signed by the fleet's own CA.
  Only the hubs' certificates may serve (extended key usage serverAuth); every role's may
  connect (clientAuth), so an agent's certificate cannot pose as the world;
* by a user name (the role) and a password (Zenoh's ``usrpwd``), which the hub checks against
  its dictionary.

The hub's access control (:mod:`fleet.net.acl`) names each role by both (its certificate's
common name *and* its user name), so a role is what both say it is, or nothing.

Layout (made by ``fleet keys CONFIG --out DIR``, :mod:`fleet.net.pki`): directories 0700,
files 0600; each role's directory is self-contained, so it is the one thing to copy to that
role's host::

    DIR/fleet-keys.json       what was made: scenario, roles, validity
    DIR/<role>/identity.json  the role, the scenario, the hub names, the end of validity
              /ca.pem         the fleet's CA certificate (its private key is never written)
              /cert.pem       the role's certificate
              /key.pem        its private key (PKCS#8)
              /password       its Zenoh password
              /origin.key     its origin key (world, supervisor, agents; :mod:`fleet.net.origin`)
              /users.txt      hubs only: every role's user name and password (Zenoh's format)
              /acl.json5      the router only: the access control it enforces

``cryptography`` is imported only to check certificates.
"""

from __future__ import annotations

import datetime as dt
import json
import stat
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fleet.core.errors import BadInputError

WORLD = "world"
SUPERVISOR = "supervisor"
LAUNCHER = "launcher"
ROUTER = "router"
#: the roles that may serve as the hub the others connect to
HUBS = (WORLD, ROUTER)
#: the names every hub certificate holds, so that a run on one host verifies them
LOCAL_NAMES = ("localhost", "127.0.0.1")

MANIFEST = "fleet-keys.json"
IDENTITY = "identity.json"
CA_FILE = "ca.pem"
CERT_FILE = "cert.pem"
KEY_FILE = "key.pem"
PASSWORD_FILE = "password"
ORIGIN_FILE = "origin.key"
USERS_FILE = "users.txt"
ACL_FILE = "acl.json5"
LAYOUT_VERSION = 1
DEFAULT_DAYS = 365
#: how far back a certificate's validity starts, for hosts whose clocks differ a little
CLOCK_SKEW = dt.timedelta(minutes=5)


def agent_role(i: int) -> str:
    return f"agent-{i}"


def roles_of(ids: Iterable[int]) -> list[str]:
    """Every role of a fleet with these agent ids, the hubs first."""
    return [WORLD, ROUTER, SUPERVISOR, LAUNCHER, *(agent_role(i) for i in ids)]


def has_origin(role: str) -> bool:
    """Does this role tag what it sends (:mod:`fleet.net.origin`)? All but the router and the
    launcher."""
    return role not in (ROUTER, LAUNCHER)


# ---- loading and checking credentials ----------------------------------------------------


@dataclass(frozen=True)
class Credentials:
    """One role's credentials, loaded and checked (:func:`load_credentials`)."""

    role: str
    dir: Path
    ca: Path
    cert: Path
    key: Path
    user: str
    password: str
    not_after: dt.datetime
    hub_names: tuple[str, ...] = ()
    #: the hub's dictionary of every role's user name and password (hubs only)
    users: Path | None = None
    #: this role's origin key (the world: the root every other is derived from)
    origin: bytes | None = None
    #: the router's access control (``acl.json5``)
    acl: Path | None = None

    @property
    def hub(self) -> bool:
        return self.role in HUBS


def role_dir(path: str | Path, role: str) -> Path:
    """``--secure DIR``: the role's own directory, ``DIR/<role>`` (what ``fleet keys`` made) or
    ``DIR`` itself when it is that role's (copied to its host alone)."""
    base = Path(path)
    if not base.is_dir():
        raise BadInputError(
            f"--secure: no such directory {str(base)!r} (make one with fleet keys CONFIG --out DIR)"
        )
    if (base / role / IDENTITY).is_file():
        return base / role
    if (base / IDENTITY).is_file():
        return base
    raise BadInputError(
        f"--secure: {str(base / role / IDENTITY)!r}: no such file: {str(base)!r} holds no "
        f"credentials for {role} (make them with fleet keys CONFIG --out DIR)"
    )


def read_checked(path: Path, private: bool) -> bytes:
    """A credential file's bytes; a private one must be readable by its owner only. Every
    problem is a :class:`BadInputError` naming the file."""
    try:
        st = path.stat()
    except FileNotFoundError:
        raise BadInputError(f"{str(path)!r}: missing (made by fleet keys)") from None
    except OSError as err:
        raise BadInputError(f"{str(path)!r}: {err.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise BadInputError(f"{str(path)!r}: not a file")
    if private and st.st_mode & 0o077:
        raise BadInputError(
            f"{str(path)!r}: permissions {stat.S_IMODE(st.st_mode):04o} are too open; it must "
            f"be readable by its owner only (chmod 600 {path})"
        )
    try:
        return path.read_bytes()
    except OSError as err:
        raise BadInputError(f"{str(path)!r}: {err.strerror}") from None


def _load_cert(path: Path) -> Any:
    from cryptography import x509

    data = read_checked(path, private=False)
    try:
        return x509.load_pem_x509_certificate(data)
    except ValueError as err:
        raise BadInputError(f"{str(path)!r}: not a PEM certificate ({err})") from None


def _check_dates(path: Path, cert: Any, now: dt.datetime, what: str) -> None:
    if cert.not_valid_after_utc <= now:
        raise BadInputError(
            f"{str(path)!r}: the {what} expired on {cert.not_valid_after_utc:%Y-%m-%d %H:%M} UTC "
            "(make new credentials with fleet keys)"
        )
    if cert.not_valid_before_utc > now + CLOCK_SKEW:
        raise BadInputError(
            f"{str(path)!r}: the {what} is not valid before "
            f"{cert.not_valid_before_utc:%Y-%m-%d %H:%M} UTC (is this host's clock right?)"
        )


def load_credentials(path: str | Path, role: str, *, now: dt.datetime | None = None) -> Credentials:
    """Load and check ``role``'s credentials under ``path`` (see :func:`role_dir`). Every
    problem is a :class:`BadInputError` naming the file: missing, too open (a private file
    readable by others), unreadable, not what it should be, expired or not yet valid, not
    signed by the CA beside it, a key that is not the certificate's, or another role's."""
    from cryptography.hazmat.primitives import serialization

    d = role_dir(path, role)
    ident_path = d / IDENTITY
    try:
        ident = json.loads(read_checked(ident_path, private=False))
        got_role = ident["role"]
        hub_names = tuple(str(n) for n in ident.get("hub_names", ()))
    except (ValueError, KeyError, TypeError) as err:
        raise BadInputError(f"{str(ident_path)!r}: not a fleet identity ({err})") from None
    if got_role != role:
        raise BadInputError(
            f"{str(ident_path)!r}: these are {got_role}'s credentials, not {role}'s"
        )
    now = now or dt.datetime.now(dt.UTC)
    ca_path, cert_path, key_path = d / CA_FILE, d / CERT_FILE, d / KEY_FILE
    ca = _load_cert(ca_path)
    _check_dates(ca_path, ca, now, "CA certificate")
    cert = _load_cert(cert_path)
    _check_dates(cert_path, cert, now, "certificate")
    try:
        cert.verify_directly_issued_by(ca)
    except Exception:
        raise BadInputError(
            f"{str(cert_path)!r}: not signed by the CA in {str(ca_path)!r} (credentials of "
            "another fleet?)"
        ) from None
    from cryptography.x509.oid import NameOID

    cns = [a.value for a in cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)]
    if cns != [role]:
        raise BadInputError(f"{str(cert_path)!r}: the certificate is {cns}'s, not {role}'s")
    try:
        key = serialization.load_pem_private_key(read_checked(key_path, private=True), None)
    except (ValueError, TypeError) as err:
        raise BadInputError(
            f"{str(key_path)!r}: not an unencrypted PEM private key ({err})"
        ) from None
    spki = serialization.PublicFormat.SubjectPublicKeyInfo
    der = serialization.Encoding.DER
    if key.public_key().public_bytes(der, spki) != cert.public_key().public_bytes(der, spki):
        raise BadInputError(f"{str(key_path)!r}: not the private key of {str(cert_path)!r}")
    pw_path = d / PASSWORD_FILE
    password = read_checked(pw_path, private=True).decode("utf-8", "replace").strip()
    if not password or ":" in password or "\n" in password:
        raise BadInputError(f"{str(pw_path)!r}: not a password (one line, no ':')")
    origin = None
    if has_origin(role):
        o_path = d / ORIGIN_FILE
        raw = read_checked(o_path, private=True)
        try:
            origin = bytes.fromhex(raw.decode("ascii").strip())
        except (ValueError, UnicodeDecodeError):
            origin = b""
        if len(origin) != 32:
            raise BadInputError(f"{str(o_path)!r}: not an origin key (64 hex digits)")
    users = None
    if role in HUBS:
        users = d / USERS_FILE
        text = read_checked(users, private=True).decode("utf-8", "replace")
        if not any(line.partition(":")[0] == role for line in text.splitlines()):
            raise BadInputError(f"{str(users)!r}: no entry for {role}")
    acl = None
    if role == ROUTER:
        acl = d / ACL_FILE
        read_checked(acl, private=False)
    return Credentials(
        role=role,
        dir=d,
        ca=ca_path,
        cert=cert_path,
        key=key_path,
        user=role,
        password=password,
        not_after=cert.not_valid_after_utc,
        hub_names=hub_names,
        users=users,
        origin=origin,
        acl=acl,
    )


# ---- the Zenoh settings of a secure session ----------------------------------------------


def _host(endpoint: str) -> str:
    rest = endpoint.partition("/")[2].split("#", 1)[0]
    host = rest.rpartition(":")[0]
    return host[1:-1] if host.startswith("[") and host.endswith("]") else host


def check_endpoints(flag: str, endpoints: Iterable[str]) -> None:
    """A secure session speaks TLS only: every endpoint is ``tls/HOST:PORT``."""
    for e in endpoints:
        if not e.startswith("tls/"):
            raise BadInputError(
                f"{flag}: {e!r} is not a TLS endpoint; with --secure every endpoint is "
                f"tls/HOST:PORT (e.g. tls/{_host(e) or '127.0.0.1'}:7447)"
            )


def session_settings(
    creds: Credentials,
    *,
    hub: bool,
    connect: Sequence[str] = (),
    acl: Mapping[str, Any] | None = None,
) -> list[tuple[str, Any]]:
    """The Zenoh config entries (key, value) of a session with these credentials: TLS only,
    mutual TLS against the fleet's CA, the role's user name and password; a ``hub`` (a router
    the others connect to) also serves with its certificate, checks every user against its
    dictionary and enforces ``acl``. The server's name is verified when every endpoint it is
    reached at is one of the names its certificate holds (``fleet keys --host``); otherwise
    the fleet's CA and the serverAuth usage, which only hub certificates carry, vouch for it."""
    if hub and not creds.hub:
        raise BadInputError(
            f"--secure: {creds.role}'s certificate ({str(creds.cert)!r}) may not serve: only the "
            "world's or a router's may (--mode router)"
        )
    verify = bool(connect) and all(_host(e) in creds.hub_names for e in connect)
    tls: dict[str, Any] = {
        "root_ca_certificate": str(creds.ca),
        "enable_mtls": True,
        "connect_certificate": str(creds.cert),
        "connect_private_key": str(creds.key),
        "verify_name_on_connect": verify,
        "close_link_on_expiration": True,
    }
    auth: dict[str, Any] = {"user": creds.user, "password": creds.password}
    if hub:
        tls["listen_certificate"] = str(creds.cert)
        tls["listen_private_key"] = str(creds.key)
        auth["dictionary_file"] = str(creds.users)
    out: list[tuple[str, Any]] = [
        ("transport/link/protocols", ["tls"]),
        ("transport/link/tls", tls),
        ("transport/auth/usrpwd", auth),
    ]
    if hub and acl is not None:
        out.append(("access_control", dict(acl)))
    return out
