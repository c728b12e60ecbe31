"""``fleet keys``: the fleet's own CA and every role's credentials, in the layout
:mod:`fleet.net.identity` describes and loads. The CA's private key is never written."""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
import os
import secrets
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fleet.core.errors import BadInputError
from fleet.net.acl import access_control, render_acl
from fleet.net.identity import (
    ACL_FILE,
    CA_FILE,
    CERT_FILE,
    CLOCK_SKEW,
    DEFAULT_DAYS,
    HUBS,
    IDENTITY,
    KEY_FILE,
    LAYOUT_VERSION,
    LOCAL_NAMES,
    MANIFEST,
    ORIGIN_FILE,
    PASSWORD_FILE,
    ROUTER,
    USERS_FILE,
    WORLD,
    has_origin,
    roles_of,
)
from fleet.net.origin import derive_origin

if TYPE_CHECKING:
    from fleet.core.config import Scenario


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


@dataclass(frozen=True)
class _Validity:
    start: dt.datetime
    end: dt.datetime


def _usage(ca: bool) -> Any:
    from cryptography import x509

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


def _make_ca(scenario_name: str, v: _Validity) -> tuple[Any, Any]:
    """The fleet's CA: its private key (kept in memory only) and its certificate."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "fleet"),
            x509.NameAttribute(
                NameOID.COMMON_NAME, f"fleet CA {scenario_name} {secrets.token_hex(4)}"
            ),
        ]
    )
    ca_cert = (
        x509.CertificateBuilder()
        .subject_name(ca_name)
        .issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(v.start)
        .not_valid_after(v.end + dt.timedelta(days=1))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(_usage(True), critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), False)
        .sign(ca_key, hashes.SHA256())
    )
    return ca_key, ca_cert


def _role_cert(
    role: str, ca_key: Any, ca_cert: Any, names: Sequence[str], v: _Validity
) -> tuple[Any, Any]:
    """A role's private key and certificate: its common name is the role; a hub's may also
    serve (serverAuth) under the names it is reached at."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    hub = role in HUBS
    key = ec.generate_private_key(ec.SECP256R1())
    eku = [ExtendedKeyUsageOID.CLIENT_AUTH] + ([ExtendedKeyUsageOID.SERVER_AUTH] if hub else [])
    san = [x509.DNSName(role)] + ([_san_entry(n) for n in names] if hub else [])
    subject = x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "fleet"),
            x509.NameAttribute(NameOID.COMMON_NAME, role),
        ]
    )
    cert = (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(v.start)
        .not_valid_after(v.end)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(_usage(False), critical=True)
        .add_extension(x509.ExtendedKeyUsage(eku), critical=False)
        .add_extension(x509.SubjectAlternativeName(san), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), False
        )
        .sign(ca_key, hashes.SHA256())
    )
    return key, cert


@dataclass(frozen=True)
class _Fleet:
    """What every role's directory is written from."""

    scenario: str
    names: list[str]
    end: dt.datetime
    ca_pem: bytes
    passwords: dict[str, str]
    root: bytes
    users: bytes
    acl_file: bytes


def _write_role(d: Path, role: str, key: Any, cert: Any, f: _Fleet) -> None:
    from cryptography.hazmat.primitives import serialization

    pem = serialization.Encoding.PEM
    _private_dir(d)
    identity = {
        "fleet_keys": LAYOUT_VERSION,
        "role": role,
        "scenario": f.scenario,
        "hub_names": f.names,
        "not_after": f.end.isoformat(),
    }
    _write_private(d / IDENTITY, (json.dumps(identity, indent=2) + "\n").encode())
    _write_private(d / CA_FILE, f.ca_pem)
    _write_private(d / CERT_FILE, cert.public_bytes(pem))
    _write_private(
        d / KEY_FILE,
        key.private_bytes(pem, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()),
    )
    _write_private(d / PASSWORD_FILE, f.passwords[role].encode() + b"\n")
    if role == WORLD:
        _write_private(d / ORIGIN_FILE, f.root.hex().encode() + b"\n")
    elif has_origin(role):
        _write_private(d / ORIGIN_FILE, derive_origin(f.root, role).hex().encode() + b"\n")
    if role in HUBS:
        _write_private(d / USERS_FILE, f.users)
    if role == ROUTER:
        _write_private(d / ACL_FILE, f.acl_file)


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
    from cryptography.hazmat.primitives import serialization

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
    v = _Validity(not_before or now - CLOCK_SKEW, not_after or now + dt.timedelta(days=days))
    ca_key, ca_cert = _make_ca(sc.run.name, v)
    roles = roles_of(sc.ids)
    passwords = {r: secrets.token_urlsafe(24) for r in roles}
    fleet = _Fleet(
        scenario=sc.run.name,
        names=names,
        end=v.end,
        ca_pem=ca_cert.public_bytes(serialization.Encoding.PEM),
        passwords=passwords,
        root=secrets.token_bytes(32),
        users="".join(f"{r}:{passwords[r]}\n" for r in roles).encode(),
        acl_file=f"// the access control of run {rid!r} (fleet keys)\n{render_acl(acl)}".encode(),
    )
    for role in roles:
        key, cert = _role_cert(role, ca_key, ca_cert, names, v)
        _write_role(out / role, role, key, cert, fleet)
    manifest = {
        "fleet_keys": LAYOUT_VERSION,
        "scenario": sc.run.name,
        "agents": list(sc.ids),
        "roles": roles,
        "run_id": rid,
        "hub_names": names,
        "created": now.isoformat(),
        "not_after": v.end.isoformat(),
    }
    _write_private(out / MANIFEST, (json.dumps(manifest, indent=2) + "\n").encode())
    return roles
