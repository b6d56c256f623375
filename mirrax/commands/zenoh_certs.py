"""``mirrax zenoh-certs``: a certificate authority, the robot's, station's and recorder's
certificates and passwords, and the Zenoh profiles of ``assets/zenoh/`` filled in to use them.

Each identity is a certificate whose common name is the role (``robot``, ``station``,
``recorder``) and a user of the same name; the robot's ACL (``assets/zenoh/robot.json5``) names
them. Keys are ECDSA P-256, which rustls (Zenoh's TLS) accepts; private keys and passwords are
written readable by their owner only. ``cryptography``, ``zenoh`` and the wire package are
imported only when a set is made: ``mirrax`` imports every subcommand's module to build its parser.
"""

from __future__ import annotations

import argparse
import datetime
import importlib.resources
import ipaddress
import os
import secrets
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mirrax.commands import CommandError

ROBOT, STATION, RECORDER = "robot", "station", "recorder"
IDENTITIES: tuple[str, ...] = (ROBOT, STATION, RECORDER)
CLIENTS: tuple[str, ...] = (STATION, RECORDER)  # the identities that log in to the robot
DEFAULT_DAYS = 730
DEFAULT_NAMESPACE, DEFAULT_PORT = "mirrax", 7447  # robot_agent.wire's (as in mirrax agent's options)
# Names the robot's certificate always carries, so tools on the robot itself can reach it.
LOOPBACK_NAMES: tuple[str, ...] = ("127.0.0.1", "localhost")


@dataclass(frozen=True, slots=True)
class ZenohSecuritySet:
    """What :func:`make_zenoh_set` wrote: one folder, and each profile's path in it."""

    folder: Path
    robot_profile: Path
    station_profile: Path
    recorder_profile: Path
    endpoint: str  # the robot's, as the profiles name it
    passwords: dict[str, str]  # user -> password, as in users.txt


@dataclass(frozen=True, slots=True)
class Issued:
    """A certificate and its private key, both PEM; ``key`` is the key object, to sign with."""

    cert_pem: bytes
    key_pem: bytes
    key: Any
    cert: Any


def _new_key() -> Any:
    from cryptography.hazmat.primitives.asymmetric import ec

    return ec.generate_private_key(ec.SECP256R1())


def _pem(cert: Any, key: Any) -> tuple[bytes, bytes]:
    from cryptography.hazmat.primitives import serialization

    return (cert.public_bytes(serialization.Encoding.PEM),
            key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                              serialization.NoEncryption()))


def make_ca(name: str, *, now: datetime.datetime, days: int) -> Issued:
    """A self-signed certificate authority that may sign leaf certificates only."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import NameOID

    key = _new_key()
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)])
    cert = (
        x509.CertificateBuilder()
        .subject_name(subject).issuer_name(subject).public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(hours=1))  # a clock a little behind still accepts it
        .not_valid_after(now + datetime.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False, key_encipherment=False,
                                     data_encipherment=False, key_agreement=False, key_cert_sign=True,
                                     crl_sign=True, encipher_only=False, decipher_only=False), critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    return Issued(*_pem(cert, key), key=key, cert=cert)


def make_leaf(ca: Issued, identity: str, names: tuple[str, ...], *, server: bool, now: datetime.datetime,
              days: int) -> Issued:
    """A certificate for ``identity`` (its common name, which the ACL matches) signed by ``ca``.
    A server's (the robot's) also names the hosts in ``names``, which TLS checks on connect."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    key = _new_key()
    usages = [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH] if server \
        else [ExtendedKeyUsageOID.CLIENT_AUTH]
    builder = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, identity)]))
        .issuer_name(ca.cert.subject).public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(hours=1))
        .not_valid_after(now + datetime.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False, key_encipherment=False,
                                     data_encipherment=False, key_agreement=False, key_cert_sign=False,
                                     crl_sign=False, encipher_only=False, decipher_only=False), critical=True)
        .add_extension(x509.ExtendedKeyUsage(usages), critical=False)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca.key.public_key()), critical=False)
    )
    if names:
        builder = builder.add_extension(x509.SubjectAlternativeName([_general_name(n) for n in names]),
                                        critical=False)
    cert = builder.sign(ca.key, hashes.SHA256())
    return Issued(*_pem(cert, key), key=key, cert=cert)


def _general_name(host: str) -> Any:
    from cryptography import x509

    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        return x509.DNSName(host)


_NOT_IN_A_STRING = '"\\\n'  # what cannot stand unescaped inside a json5 string


def _fit_for_a_profile(what: str, value: str) -> None:
    if any(c in value for c in _NOT_IN_A_STRING) or "{{" in value:
        raise ValueError(f"{what} {value!r} must not contain quotes, backslashes, newlines or '{{{{'")


def profile_template(role: str) -> str:
    """The text of ``assets/zenoh/<role>.json5`` (with its ``{{placeholders}}``)."""
    return (importlib.resources.files("mirrax_assets") / "zenoh" / f"{role}.json5").read_text(encoding="utf-8")


def render(template: str, values: dict[str, str]) -> str:
    """``template`` with each ``{{name}}`` replaced; a placeholder left unfilled, or a value that
    cannot stand inside a json5 string, is an error."""
    text = template
    for name, value in values.items():
        if any(c in value for c in _NOT_IN_A_STRING):
            raise ValueError(f"{{{{{name}}}}} {value!r} must not contain quotes, backslashes or newlines")
        text = text.replace("{{" + name + "}}", value)
    if "{{" in text:
        start = text.index("{{")
        raise ValueError(f"profile template has an unfilled placeholder {text[start:text.index('}}', start) + 2]}")
    import zenoh

    try:
        zenoh.Config.from_json5(text)  # what Zenoh will read: a value that broke the json5 shows here
    except zenoh.ZError as exc:
        where, why = str(exc).strip().splitlines()[0], str(exc).strip().splitlines()[-1].strip(" =")
        raise ValueError(f"the filled-in profile is not a valid Zenoh config ({where.strip(' ->')}: {why})") from None
    return text


def _host_endpoint(host: str, port: int) -> str:
    from robot_agent.wire.session import validate_endpoint

    try:
        literal = ipaddress.ip_address(host)
    except ValueError:
        address = host
    else:
        address = f"[{host}]" if literal.version == 6 else host
    try:
        return validate_endpoint(f"tls/{address}:{port}", listening=False)
    except ValueError as exc:
        raise ValueError(f"--robot-host {host!r} / --port {port}: {exc}") from None


def _write_private(path: Path, data: bytes) -> None:
    # Created 0600 before any byte is written: a key is never readable by others, even briefly.
    # An old file goes first: opening it would keep whatever mode it had.
    path.unlink(missing_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _outputs(folder: Path) -> list[Path]:
    names = ["ca.pem", "ca.key", "users.txt"]
    names += [f"{who}.{ext}" for who in IDENTITIES for ext in ("pem", "key", "json5")]
    return [folder / n for n in names]


def make_zenoh_set(
    out: Path,
    *,
    namespace: str = DEFAULT_NAMESPACE,
    robot_host: str = "127.0.0.1",
    port: int = DEFAULT_PORT,
    cert_dir: Path | None = None,
    days: int = DEFAULT_DAYS,
    force: bool = False,
) -> ZenohSecuritySet:
    """Write the CA, the three identities' certificates and keys, ``users.txt`` and the filled-in
    profiles into ``out``. The robot listens on ``tls/<robot_host>:<port>`` and its certificate
    names that host (and loopback); the profiles name the files as under ``cert_dir`` (default:
    ``out``), the folder they will be in on each machine. ValueError names a bad input."""
    from robot_agent.wire.keys import validate_namespace

    validate_namespace(namespace)
    if days < 1:
        raise ValueError(f"--days must be at least 1, got {days}")
    endpoint = _host_endpoint(robot_host, port)
    _fit_for_a_profile("--ns", namespace)
    certs = (cert_dir if cert_dir is not None else out).expanduser().absolute()
    _fit_for_a_profile("certificate folder", str(certs))
    existing = [p for p in _outputs(out) if p.exists()]
    if existing and not force:
        raise ValueError(f"{existing[0]} exists: pass --force to replace the whole set")
    passwords = {who: secrets.token_urlsafe(24) for who in CLIENTS}  # url-safe: no ':' nor quotes
    common = {"ns": namespace, "certs": str(certs), "connect": endpoint, "listen": endpoint}
    profiles = {who: render(profile_template(who), {**common, "password": passwords.get(who, "")})
                for who in IDENTITIES}  # before any file is written: a bad value leaves nothing behind

    out.mkdir(parents=True, exist_ok=True)

    now = datetime.datetime.now(datetime.UTC)
    ca = make_ca(f"MIRRAX {namespace} Zenoh CA", now=now, days=days)
    (out / "ca.pem").write_bytes(ca.cert_pem)
    _write_private(out / "ca.key", ca.key_pem)
    for who in IDENTITIES:
        names = tuple(dict.fromkeys((*LOOPBACK_NAMES, robot_host))) if who == ROBOT else ()
        leaf = make_leaf(ca, who, names, server=who == ROBOT, now=now, days=days)
        (out / f"{who}.pem").write_bytes(leaf.cert_pem)
        _write_private(out / f"{who}.key", leaf.key_pem)

    _write_private(out / "users.txt", "".join(f"{u}:{p}\n" for u, p in passwords.items()).encode())
    for who, text in profiles.items():
        _write_private(out / f"{who}.json5", text.encode())
    return ZenohSecuritySet(out, out / "robot.json5", out / "station.json5", out / "recorder.json5", endpoint,
                            passwords)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("zenoh-certs", help="certificates, passwords and Zenoh profiles for a TLS link with an ACL")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="folder to write the set into")
    p.add_argument("--robot-host", default="127.0.0.1", metavar="HOST",
                   help="the robot's host name or address, as stations connect to it (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"the robot's TLS port (default {DEFAULT_PORT})")
    p.add_argument("--ns", default=DEFAULT_NAMESPACE, help="robot namespace the ACL protects (default mirrax)")
    p.add_argument("--cert-dir", type=Path, default=None, metavar="DIR",
                   help="folder the profiles name for the files, as installed on each machine (default: --out)")
    p.add_argument("--days", type=int, default=DEFAULT_DAYS, help=f"validity in days (default {DEFAULT_DAYS})")
    p.add_argument("--force", action="store_true", help="replace a set already in --out")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        made = make_zenoh_set(args.out, namespace=args.ns, robot_host=args.robot_host, port=args.port,
                              cert_dir=args.cert_dir, days=args.days, force=args.force)
    except (ValueError, OSError) as exc:
        raise CommandError(str(exc).splitlines()[0]) from None
    print(f"wrote a CA, {', '.join(IDENTITIES)} certificates, users.txt and profiles in {made.folder}; "
          f"stations connect to {made.endpoint}")
    return 0
