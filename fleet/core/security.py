"""Security: each role's identity, its credentials, the access control and the Zenoh settings.

Identities. Every process of a networked run is one of the roles ``world``, ``supervisor``,
``launcher`` (``fleet up``'s observer), ``router`` (``fleet router``) or ``agent-<i>``. A role
proves who it is twice over, to the node it connects to (the *hub*: the world, or a router):

* by a certificate (mutual TLS): its common name is the role, signed by the fleet's own CA.
  Only the hubs' certificates may serve (extended key usage serverAuth); every role's may
  connect (clientAuth), so an agent's certificate cannot pose as the world;
* by a user name (the role) and a password (Zenoh's ``usrpwd``), which the hub checks against
  its dictionary.

The hub's access control names each role by both (its certificate's common name *and* its
user name), so a role is what both say it is, or nothing.

Layout (``fleet keys CONFIG --out DIR``): directories 0700, files 0600; each role's directory
is self-contained, so it is the one thing to copy to that role's host::

    DIR/fleet-keys.json       what was made: scenario, roles, validity
    DIR/<role>/identity.json  the role, the scenario, the hub names, the end of validity
              /ca.pem         the fleet's CA certificate (its private key is never written)
              /cert.pem       the role's certificate
              /key.pem        its private key (PKCS#8)
              /password       its Zenoh password
              /origin.key     its origin key (world, supervisor, agents; see Origin below)
              /users.txt      hubs only: every role's user name and password (Zenoh's format)
              /acl.json5      the router only: the access control it enforces

Access control (:func:`access_control`), generated from the scenario, deny by default:

* agent i may subscribe only to ``agent/<i>/obs`` (its pose and the positions its radio sends
  it), publish only ``agent/<i>/cmd`` and ``agent/<i>/stats``, declare only the liveliness
  token ``alive/agent/<i>``, and watch only the world's and the supervisor's tokens;
* only the world may publish poses and positions (``agent/<i>/obs``), ``world/state``,
  ``world/done`` and ``world/fault``, and declare ``alive/world``;
* only the supervisor may subscribe to everything (``fleet/<run>/**``); it publishes
  ``supervisor/*``;
* the launcher hears the supervisor's reports and the world's end and fault requests, and
  answers those (``launcher/fault``);
* everything else is denied (queries, replies, queryables, other keys, other runs).

Every role may be told which subscriptions exist (egress ``declare_subscriber`` on the run's
keys): that carries no data, and a Zenoh client routes a publication only to subscriptions it
has been told of.

Origin tags (defence in depth, :class:`Origin`): the world tags what it sends to agent i with
agent i's origin key and what it sends the supervisor with the supervisor's; agent i tags its
commands with its own, the supervisor its acks. A receiver drops (and counts) a message whose
tag is not right, so even through a hub without this access control (a router of one's own) a
role cannot forge the world's states or positions, or another agent's commands. The world
holds the root key; every other key is derived from it and the role's name (HMAC-SHA256). A
tag is keyed BLAKE2b (RFC 7693, a MAC in its keyed mode) of 16 bytes: unlike ``hmac.digest``
it does not release the GIL on a short message, which in a process with busy threads costs a
wait for the GIL on every message (measured: 2 µs alone, 68 µs beside one busy thread).

This module is pure (no Zenoh); ``cryptography`` is imported only to make or check
certificates.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import hmac
import ipaddress
import json
import os
import secrets
import stat
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fleet.core.errors import BadInputError

if TYPE_CHECKING:
    from fleet.core.config import Scenario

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
#: the length of an origin tag (bytes of keyed BLAKE2b)
TAG_BYTES = 16
#: hashlib releases the GIL while it hashes this many bytes or more at once; fed in smaller
#: pieces, a tag never waits to take the GIL back
_GIL_FREE_CHUNK = 2047
_PERSON = b"fleet origin"


def agent_role(i: int) -> str:
    return f"agent-{i}"


def roles_of(ids: Iterable[int]) -> list[str]:
    """Every role of a fleet with these agent ids, the hubs first."""
    return [WORLD, ROUTER, SUPERVISOR, LAUNCHER, *(agent_role(i) for i in ids)]


def _has_origin(role: str) -> bool:
    return role not in (ROUTER, LAUNCHER)


# ---- access control ----------------------------------------------------------------------


def _run_prefix(run_id: str) -> str:
    if run_id != "*":
        from fleet.core.wire import check_run_id

        check_run_id(run_id)
    return f"fleet/{run_id}"


def role_permissions(ids: Sequence[int], run_id: str) -> dict[str, dict[str, dict[str, list[str]]]]:
    """role -> flow (``ingress``: from the role to the hub; ``egress``: from the hub to the
    role) -> Zenoh ACL message -> the key expressions allowed. ``run_id`` ``"*"``: any run."""
    f = _run_prefix(run_id)
    everything = [f"{f}/**"]
    alive_hub = [f"{f}/alive/world", f"{f}/alive/supervisor"]
    perms: dict[str, dict[str, dict[str, list[str]]]] = {
        WORLD: {
            "ingress": {
                "put": [
                    *(f"{f}/agent/{i}/obs" for i in ids),
                    f"{f}/world/state",
                    f"{f}/world/done",
                    f"{f}/world/fault",
                ],
                "declare_subscriber": [
                    f"{f}/agent/*/cmd",
                    f"{f}/supervisor/ack",
                    f"{f}/launcher/fault",
                ],
                "liveliness_token": [f"{f}/alive/world"],
                "declare_liveliness_subscriber": [f"{f}/alive/**"],
            },
            "egress": {
                "put": [
                    *(f"{f}/agent/{i}/cmd" for i in ids),
                    f"{f}/supervisor/ack",
                    f"{f}/launcher/fault",
                ],
                "declare_subscriber": everything,
                "liveliness_token": [f"{f}/alive/**"],
            },
        },
        SUPERVISOR: {
            "ingress": {
                "put": [f"{f}/supervisor/*"],
                "declare_subscriber": everything,
                "liveliness_token": [f"{f}/alive/supervisor"],
                "declare_liveliness_subscriber": [f"{f}/alive/**"],
            },
            "egress": {
                "put": everything,
                "declare_subscriber": everything,
                "liveliness_token": [f"{f}/alive/**"],
            },
        },
        LAUNCHER: {
            "ingress": {
                "put": [f"{f}/launcher/fault"],
                "declare_subscriber": [
                    f"{f}/supervisor/*",
                    f"{f}/world/done",
                    f"{f}/world/fault",
                ],
                "declare_liveliness_subscriber": [f"{f}/alive/**"],
            },
            "egress": {
                "put": [f"{f}/supervisor/*", f"{f}/world/done", f"{f}/world/fault"],
                "declare_subscriber": everything,
                "liveliness_token": [f"{f}/alive/**"],
            },
        },
    }
    for i in ids:
        own = f"{f}/agent/{i}"
        perms[agent_role(i)] = {
            "ingress": {
                "put": [f"{own}/cmd", f"{own}/stats"],
                "declare_subscriber": [f"{own}/obs"],
                "liveliness_token": [f"{f}/alive/agent/{i}"],
                "declare_liveliness_subscriber": alive_hub,
            },
            "egress": {
                "put": [f"{own}/obs"],
                "declare_subscriber": everything,
                "liveliness_token": alive_hub,
            },
        }
    return perms


def access_control(ids: Sequence[int], run_id: str) -> dict[str, Any]:
    """Zenoh's ``access_control`` section for a fleet with these agent ids and this run id:
    deny by default, and one subject (common name and user name both the role) and one policy
    per role, with the rules of :func:`role_permissions`."""
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for role, flows in role_permissions(ids, run_id).items():
        subjects.append({"id": role, "cert_common_names": [role], "usernames": [role]})
        ids_of_role = []
        for flow, messages in flows.items():
            for message, key_exprs in messages.items():
                rid = f"{role} {flow} {message}"
                rules.append(
                    {
                        "id": rid,
                        "permission": "allow",
                        "flows": [flow],
                        "messages": [message],
                        "key_exprs": list(key_exprs),
                    }
                )
                ids_of_role.append(rid)
        policies.append({"id": role, "rules": ids_of_role, "subjects": [role]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def acl_text(sc: Scenario, run_id: str, source: str = "") -> str:
    """``fleet acl``: a Zenoh JSON5 config holding the run's access control, for review or for
    a router of one's own (its TLS and auth settings: see the README, Security)."""
    head = [
        f"// fleet acl {source}".rstrip(),
        f"// the access control of run {run_id!r} (scenario {sc.run.name!r}, agents "
        f"{', '.join(map(str, sc.ids))}); deny by default",
        "// a role is named by its certificate's common name and its user name, both the role",
    ]
    return "\n".join(head) + "\n" + render_acl(access_control(sc.ids, run_id))


def render_acl(acl: Mapping[str, Any]) -> str:
    """``{"access_control": acl}`` as JSON (valid JSON5), one rule, subject or policy a line."""
    entries = []
    for k, v in acl.items():
        if isinstance(v, list):
            items = ",\n".join(f"      {json.dumps(item)}" for item in v)
            entries.append(f"    {json.dumps(k)}: [\n{items}\n    ]")
        else:
            entries.append(f"    {json.dumps(k)}: {json.dumps(v)}")
    return '{\n  "access_control": {\n' + ",\n".join(entries) + "\n  }\n}\n"


# ---- making the credentials --------------------------------------------------------------


def _write_private(path: Path, data: bytes) -> None:
    """Write a new file readable by its owner only (created 0600, never wider)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        os.write(fd, data)
    finally:
        os.close(fd)
    os.chmod(path, 0o600)  # whatever the umask


def _private_dir(path: Path) -> None:
    path.mkdir(mode=0o700, parents=True, exist_ok=True)
    os.chmod(path, 0o700)


def _san_entry(name: str) -> Any:
    from cryptography import x509

    try:
        return x509.IPAddress(ipaddress.ip_address(name))
    except ValueError:
        return x509.DNSName(name)


def _check_host(name: str) -> str:
    try:
        ipaddress.ip_address(name)
        return name
    except ValueError:
        pass
    labels = name.split(".")
    if (
        not name
        or len(name) > 253
        or not all(
            lb and len(lb) <= 63 and lb.replace("-", "").isalnum() and lb[0] != "-" for lb in labels
        )
    ):
        raise BadInputError(f"--host: {name!r} is neither an IP address nor a host name")
    return name


def derive_origin(root: bytes, role: str) -> bytes:
    """A role's origin key, from the world's root key."""
    return hmac.digest(root, b"fleet origin key\x00" + role.encode(), "sha256")


def make_keys(
    sc: Scenario,
    out: Path,
    *,
    days: int = DEFAULT_DAYS,
    hosts: Sequence[str] = (),
    run_id: str | None = None,
    not_before: dt.datetime | None = None,
    not_after: dt.datetime | None = None,
) -> list[str]:
    """``fleet keys``: a CA and every role's credentials for scenario ``sc`` in ``out`` (a new or
    empty directory). ``hosts``: the names or addresses the hub (world or router) is reached at,
    beside localhost; ``run_id``: the run the router's ACL is for (default the scenario's name,
    ``"*"`` for any). ``not_before``/``not_after`` replace the validity (tests). Returns the
    roles made."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    if not 1 <= days <= 36500:
        raise BadInputError(f"--days: expected 1 to 36500 days, got {days}")
    names = list(dict.fromkeys([*LOCAL_NAMES, *(_check_host(h) for h in hosts)]))
    rid = run_id or sc.run.name
    acl = access_control(sc.ids, rid)  # checks the run id before anything is written
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise BadInputError(
            f"--out: {str(out)!r} exists and is not an empty directory; choose a new one"
        )
    try:
        _private_dir(out)
    except OSError as err:
        raise BadInputError(f"--out: cannot make {str(out)!r}: {err.strerror}") from None
    now = dt.datetime.now(dt.UTC)
    start = not_before or now - CLOCK_SKEW
    end = not_after or now + dt.timedelta(days=days)
    pem = serialization.Encoding.PEM

    def usage(ca: bool) -> x509.KeyUsage:
        return x509.KeyUsage(
            digital_signature=True,
            content_commitment=False,
            key_encipherment=False,
            data_encipherment=False,
            key_agreement=False,
            key_cert_sign=ca,
            crl_sign=ca,
            encipher_only=False,
            decipher_only=False,
        )

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "fleet"),
            x509.NameAttribute(
                NameOID.COMMON_NAME, f"fleet CA {sc.run.name} {secrets.token_hex(4)}"
            ),
        ]
    )
    ca_cert = (
        x509.CertificateBuilder()
        .subject_name(ca_name)
        .issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(end + dt.timedelta(days=1))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(usage(True), critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), False)
        .sign(ca_key, hashes.SHA256())
    )
    ca_pem = ca_cert.public_bytes(pem)
    roles = roles_of(sc.ids)
    passwords = {r: secrets.token_urlsafe(24) for r in roles}
    root = secrets.token_bytes(32)
    users = "".join(f"{r}:{passwords[r]}\n" for r in roles).encode()
    for role in roles:
        hub = role in HUBS
        key = ec.generate_private_key(ec.SECP256R1())
        eku = [ExtendedKeyUsageOID.CLIENT_AUTH] + ([ExtendedKeyUsageOID.SERVER_AUTH] if hub else [])
        san = [x509.DNSName(role)] + ([_san_entry(n) for n in names] if hub else [])
        cert = (
            x509.CertificateBuilder()
            .subject_name(
                x509.Name(
                    [
                        x509.NameAttribute(NameOID.ORGANIZATION_NAME, "fleet"),
                        x509.NameAttribute(NameOID.COMMON_NAME, role),
                    ]
                )
            )
            .issuer_name(ca_name)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(start)
            .not_valid_after(end)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(usage(False), critical=True)
            .add_extension(x509.ExtendedKeyUsage(eku), critical=False)
            .add_extension(x509.SubjectAlternativeName(san), critical=False)
            .add_extension(
                x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), False
            )
            .sign(ca_key, hashes.SHA256())
        )
        d = out / role
        _private_dir(d)
        identity = {
            "fleet_keys": LAYOUT_VERSION,
            "role": role,
            "scenario": sc.run.name,
            "hub_names": names,
            "not_after": end.isoformat(),
        }
        _write_private(d / IDENTITY, (json.dumps(identity, indent=2) + "\n").encode())
        _write_private(d / CA_FILE, ca_pem)
        _write_private(d / CERT_FILE, cert.public_bytes(pem))
        _write_private(
            d / KEY_FILE,
            key.private_bytes(pem, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()),
        )
        _write_private(d / PASSWORD_FILE, passwords[role].encode() + b"\n")
        if role == WORLD:
            _write_private(d / ORIGIN_FILE, root.hex().encode() + b"\n")
        elif _has_origin(role):
            _write_private(d / ORIGIN_FILE, derive_origin(root, role).hex().encode() + b"\n")
        if hub:
            _write_private(d / USERS_FILE, users)
        if role == ROUTER:
            _write_private(
                d / ACL_FILE,
                f"// the access control of run {rid!r} (fleet keys)\n{render_acl(acl)}".encode(),
            )
    manifest = {
        "fleet_keys": LAYOUT_VERSION,
        "scenario": sc.run.name,
        "agents": list(sc.ids),
        "roles": roles,
        "run_id": rid,
        "hub_names": names,
        "created": now.isoformat(),
        "not_after": end.isoformat(),
    }
    _write_private(out / MANIFEST, (json.dumps(manifest, indent=2) + "\n").encode())
    return roles


# ---- loading and checking them -----------------------------------------------------------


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


def _read(path: Path, private: bool) -> bytes:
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

    data = _read(path, private=False)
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
        ident = json.loads(_read(ident_path, private=False))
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
        key = serialization.load_pem_private_key(_read(key_path, private=True), None)
    except (ValueError, TypeError) as err:
        raise BadInputError(
            f"{str(key_path)!r}: not an unencrypted PEM private key ({err})"
        ) from None
    spki = serialization.PublicFormat.SubjectPublicKeyInfo
    der = serialization.Encoding.DER
    if key.public_key().public_bytes(der, spki) != cert.public_key().public_bytes(der, spki):
        raise BadInputError(f"{str(key_path)!r}: not the private key of {str(cert_path)!r}")
    pw_path = d / PASSWORD_FILE
    password = _read(pw_path, private=True).decode("utf-8", "replace").strip()
    if not password or ":" in password or "\n" in password:
        raise BadInputError(f"{str(pw_path)!r}: not a password (one line, no ':')")
    origin = None
    if _has_origin(role):
        o_path = d / ORIGIN_FILE
        raw = _read(o_path, private=True)
        try:
            origin = bytes.fromhex(raw.decode("ascii").strip())
        except (ValueError, UnicodeDecodeError):
            origin = b""
        if len(origin) != 32:
            raise BadInputError(f"{str(o_path)!r}: not an origin key (64 hex digits)")
    users = None
    if role in HUBS:
        users = d / USERS_FILE
        text = _read(users, private=True).decode("utf-8", "replace")
        if not any(line.partition(":")[0] == role for line in text.splitlines()):
            raise BadInputError(f"{str(users)!r}: no entry for {role}")
    acl = None
    if role == ROUTER:
        acl = d / ACL_FILE
        _read(acl, private=False)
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


def load_acl_file(path: Path) -> dict[str, Any]:
    """The ``access_control`` section of an ``acl.json5`` that :func:`make_keys` wrote (JSON,
    after its ``//`` comment lines)."""
    text = _read(path, private=False).decode("utf-8", "replace")
    body = "\n".join(ln for ln in text.splitlines() if not ln.lstrip().startswith("//"))
    try:
        acl = json.loads(body)["access_control"]
    except (ValueError, KeyError, TypeError) as err:
        raise BadInputError(f"{str(path)!r}: not an access control file ({err})") from None
    if not isinstance(acl, dict):
        raise BadInputError(f"{str(path)!r}: access_control is not a table")
    return acl


# ---- origin tags ---------------------------------------------------------------------------


def _mac(key: bytes, key_expr: str, payload: bytes) -> bytes:
    h = hashlib.blake2b(key_expr.encode() + b"\x00", key=key, digest_size=TAG_BYTES, person=_PERSON)
    if len(payload) <= _GIL_FREE_CHUNK:
        h.update(payload)
    else:
        view = memoryview(payload)
        for i in range(0, len(view), _GIL_FREE_CHUNK):
            h.update(view[i : i + _GIL_FREE_CHUNK])
    return h.digest()


class Origin:
    """Origin tags: keyed BLAKE2b of :data:`TAG_BYTES` over (key expr, NUL, payload) with the
    role's origin key, carried as the message's Zenoh attachment. ``keys``: role -> origin key,
    the roles this process tags for or checks from."""

    __slots__ = ("_keys",)

    def __init__(self, keys: Mapping[str, bytes]) -> None:
        self._keys = dict(keys)

    @classmethod
    def of(cls, creds: Credentials, ids: Iterable[int] = ()) -> Origin | None:
        """The world: every agent's and the supervisor's key, from its root; any other role:
        its own. None for a role with no origin key (router, launcher)."""
        if creds.origin is None:
            return None
        if creds.role == WORLD:
            roles = [SUPERVISOR, *(agent_role(i) for i in ids)]
            return cls({r: derive_origin(creds.origin, r) for r in roles})
        return cls({creds.role: creds.origin})

    def tag(self, role: str, key_expr: str, payload: bytes) -> bytes:
        return _mac(self._keys[role], key_expr, payload)

    def valid(self, role: str, key_expr: str, payload: bytes, tag: bytes | None) -> bool:
        k = self._keys.get(role)
        if k is None or tag is None or len(tag) != TAG_BYTES:
            return False
        return hmac.compare_digest(_mac(k, key_expr, payload), tag)
