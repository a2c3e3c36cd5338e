"""The secure profile's keys: a private CA, one certificate per node, user/password pairs.

    python -m deploy.secure init DIR --agents N [--host NAME_OR_IP ...] [--days D]
    python -m deploy.secure add DIR NAME          # one more node: agent-30, viewer-2, ...
    python -m deploy.secure show DIR              # what DIR holds, and every key's mode

Layout of DIR (see docs/deployment.md):

    ca.pem                    the CA certificate (public: every node needs it)
    ca/ca-key.pem             the CA private key (0600, in its own 0700 folder: keep it
                              off the nodes' hosts once the certificates are made)
    nodes/<name>/cert.pem     the node's certificate, common name = <name>
    nodes/<name>/key.pem      its private key (0600)
    nodes/<name>/password     its Zenoh usrpwd password (0600; user name = <name>)
    dictionary.txt            the listening side's usrpwd dictionary, user:password (0600)

Node names say the role: ``world``, ``recorder``, ``agent-<i>``, ``replay``, ``viewer``,
``bridge``. The world's certificate also names the hosts the others connect to
(``localhost``, ``127.0.0.1`` and every ``--host``): TLS checks that name on connect.
"""

from __future__ import annotations

import argparse
import datetime
import ipaddress
import os
import re
import secrets
import sys
from pathlib import Path

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from agents.runconfig import RunConfig, RunConfigError
from bus.security import (
    AUTHS,
    NodeFiles,
    ca_file,
    ca_key_file,
    dictionary_file,
    encode,
    node_config,
    node_files,
)

TOOLS = ("replay", "viewer", "bridge")
NAME_RE = re.compile(r"(world|recorder|agent-(0|[1-9][0-9]*)|(replay|viewer|bridge)(-[0-9]+)?)\Z")
DEFAULT_DAYS = 365
DEFAULT_HOSTS = ("localhost", "127.0.0.1")


class SecureError(Exception):
    """A key folder that cannot be made or used; the message names the problem."""


def node_names(n_agents: int) -> list[str]:
    """Every node of a swarm of ``n_agents``: world, recorder, the agents, the tools."""
    if isinstance(n_agents, bool) or not isinstance(n_agents, int) or n_agents < 1:
        raise SecureError(f"--agents must be an int >= 1, got {n_agents!r}")
    return ["world", "recorder", *(f"agent-{i}" for i in range(n_agents)), *TOOLS]


def check_name(name: str) -> str:
    if not isinstance(name, str) or NAME_RE.fullmatch(name) is None:
        raise SecureError(
            "a node name is world, recorder, agent-<i>, or replay/viewer/bridge[-<n>], "
            f"got {name!r}"
        )
    return name


def _write_private(path: Path, data: bytes) -> None:
    """Write ``data`` to a file that only its owner can read, from its creation on."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.fchmod(fd, 0o600)  # an existing file keeps its mode through O_CREAT
        os.write(fd, data)
    finally:
        os.close(fd)


def _write_public(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_bytes(data)
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )


def _name(cn: str) -> x509.Name:
    return x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "cyclic-pursuit swarm"),
            x509.NameAttribute(NameOID.COMMON_NAME, cn),
        ]
    )


def _san(entries: list[str]) -> x509.SubjectAlternativeName:
    names: list[x509.GeneralName] = []
    for entry in dict.fromkeys(entries):
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(entry.strip("[]"))))
        except ValueError:
            names.append(x509.DNSName(entry))
    return x509.SubjectAlternativeName(names)


def make_ca(folder: Path, days: int = DEFAULT_DAYS, label: str = "swarm CA") -> None:
    """A new CA: ``ca.pem`` and ``ca/ca-key.pem`` (0600 in a 0700 folder)."""
    key = ec.generate_private_key(ec.SECP256R1())
    now = datetime.datetime.now(datetime.UTC)
    cert = (
        x509.CertificateBuilder()
        .subject_name(_name(label))
        .issuer_name(_name(label))
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                key_cert_sign=True,
                crl_sign=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), False)
        .sign(key, hashes.SHA256())
    )
    key_path = ca_key_file(folder)
    key_path.parent.mkdir(parents=True, exist_ok=True)
    os.chmod(key_path.parent, 0o700)
    _write_private(key_path, _key_pem(key))
    _write_public(ca_file(folder), cert.public_bytes(serialization.Encoding.PEM))


def _load_ca(folder: Path) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    try:
        cert = x509.load_pem_x509_certificate(ca_file(folder).read_bytes())
        key = serialization.load_pem_private_key(ca_key_file(folder).read_bytes(), None)
    except (OSError, ValueError) as exc:
        raise SecureError(f"{folder}: no usable CA (ca.pem, ca/ca-key.pem): {exc}") from None
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise SecureError(f"{ca_key_file(folder)}: not an EC key")
    return cert, key


def make_node(
    folder: Path, name: str, hosts: tuple[str, ...] = (), days: int = DEFAULT_DAYS
) -> NodeFiles:
    """One node's certificate (signed by the folder's CA), key and usrpwd password; the
    dictionary gets its line. ``hosts``: more names the certificate is valid for."""
    files = node_files(folder, check_name(name))
    ca_cert, ca_key = _load_ca(folder)
    key = ec.generate_private_key(ec.SECP256R1())
    now = datetime.datetime.now(datetime.UTC)
    cert = (
        x509.CertificateBuilder()
        .subject_name(_name(name))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.ExtendedKeyUsage(
                [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
            ),
            critical=False,
        )
        .add_extension(_san([name, *DEFAULT_HOSTS, *hosts]), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), False
        )
        .sign(ca_key, hashes.SHA256())
    )
    files.cert.parent.mkdir(parents=True, exist_ok=True)
    os.chmod(files.cert.parent, 0o700)
    _write_private(files.key, _key_pem(key))
    _write_public(files.cert, cert.public_bytes(serialization.Encoding.PEM))
    password = secrets.token_urlsafe(24)
    _write_private(files.password, password.encode())
    _set_dictionary(folder, name, password)
    return files


def _set_dictionary(folder: Path, name: str, password: str) -> None:
    path = dictionary_file(folder)
    lines = path.read_text().splitlines() if path.exists() else []
    lines = [line for line in lines if line.partition(":")[0] != name]
    lines.append(f"{name}:{password}")
    _write_private(path, ("\n".join(lines) + "\n").encode())


def init(
    folder: Path, n_agents: int, hosts: tuple[str, ...] = (), days: int = DEFAULT_DAYS
) -> list[str]:
    """A new folder: the CA and every node of a swarm of ``n_agents``; the names made."""
    folder = Path(folder)
    names = node_names(n_agents)
    if ca_file(folder).exists() or ca_key_file(folder).exists():
        raise SecureError(f"{folder} already holds a CA: use 'add' for more nodes")
    folder.mkdir(parents=True, exist_ok=True)
    make_ca(folder, days)
    for name in names:
        make_node(folder, name, hosts if name == "world" else (), days)
    return names


def has_nodes(folder: Path, names: list[str]) -> list[str]:
    """The names of ``names`` whose credentials are missing from ``folder``."""
    missing = []
    for name in names:
        files = node_files(folder, name)
        if not (files.cert.exists() and files.key.exists() and files.password.exists()):
            missing.append(name)
    return missing


def write_config(folder: Path, name: str, config: RunConfig, out: Path, auth: str = "mtls") -> Path:
    """Write node ``name``'s Zenoh configuration for run ``config`` to ``out`` (0600: with
    usrpwd it holds the node's password), from the credentials in ``folder``."""
    folder = Path(folder).resolve()
    missing = has_nodes(folder, [check_name(name)])
    if missing:
        raise SecureError(
            f"{folder} has no credentials for {name} (python -m deploy.secure add {folder} {name})"
        )
    password = None
    if auth == "usrpwd":
        password = node_files(folder, name).password.read_text().strip()
    text = encode(
        node_config(folder, name, config.run_id, config.n_agents, auth=auth, password=password)
    )
    _write_private(Path(out), text.encode())
    return Path(out)


def write_configs(
    folder: Path, config: RunConfig, out_dir: Path, auth: str = "mtls"
) -> dict[str, Path]:
    """Every swarm node's configuration (world, recorder, agents) into ``out_dir``."""
    names = ["world", "recorder", *(f"agent-{i}" for i in range(config.n_agents))]
    missing = has_nodes(folder, names)
    if missing:
        raise SecureError(
            f"{folder} has no credentials for {', '.join(missing[:5])}"
            f"{' ...' if len(missing) > 5 else ''} (python -m deploy.secure add {folder} NAME)"
        )
    return {n: write_config(folder, n, config, Path(out_dir) / f"{n}.json5", auth) for n in names}


def prepare(
    config: RunConfig, logs: Path, secure_dir: Path | None = None, auth: str = "mtls"
) -> dict[str, Path]:
    """The launcher's part: credentials (made into ``logs/secure`` unless ``secure_dir``
    is given) and every node's configuration, in ``logs/secure/zenoh``."""
    folder = Path(secure_dir) if secure_dir is not None else Path(logs) / "secure"
    if secure_dir is None and not ca_file(folder).exists():
        init(folder, config.n_agents)
    elif not ca_file(folder).exists():
        raise SecureError(f"--secure-dir {folder}: no ca.pem (python -m deploy.secure init)")
    out_dir = Path(logs) / "secure" / "zenoh"
    out_dir.mkdir(parents=True, exist_ok=True)
    os.chmod(out_dir, 0o700)
    return write_configs(folder, config, out_dir, auth)


def check_secure_dir(
    folder: Path,
    n_agents: int,
    profile: str = "secure",
    auth: str = "mtls",
    host: str = DEFAULT_HOSTS[1],
    now: datetime.datetime | None = None,
) -> str | None:
    """What is wrong with a --secure-dir for a run of ``n_agents``, or None. With mutual
    TLS each node's certificate is checked as TLS will (``certificate_problem``); the
    world's must name ``host``, the one the others connect to."""
    if profile != "secure":
        return "needs --profile secure"
    if not ca_file(folder).exists():
        return f"{folder} has no ca.pem (make it with: python -m deploy.secure init {folder})"
    names = ["world", "recorder", *(f"agent-{i}" for i in range(n_agents))]
    missing = has_nodes(folder, names)
    if missing:
        return f"{folder} has no credentials for {', '.join(missing[:5])} (deploy.secure add)"
    if auth != "mtls":
        return None
    now = now or datetime.datetime.now(datetime.UTC)
    try:
        ca = x509.load_pem_x509_certificate(ca_file(folder).read_bytes())
    except (OSError, ValueError) as exc:
        return f"{ca_file(folder)}: not a certificate ({exc})"
    problem = _validity("the CA", ca, now)
    if problem:
        return problem
    for name in names:
        problem = certificate_problem(folder, name, ca, now, host if name == "world" else None)
        if problem:
            return f"{problem} ({node_files(folder, name).cert})"
    return None


def _validity(who: str, cert: x509.Certificate, now: datetime.datetime) -> str | None:
    if now > cert.not_valid_after_utc:
        return f"{who}'s certificate expired on {cert.not_valid_after_utc:%Y-%m-%d %H:%M} UTC"
    if now < cert.not_valid_before_utc:
        return (
            f"{who}'s certificate is not valid yet: from "
            f"{cert.not_valid_before_utc:%Y-%m-%d %H:%M} UTC (is this host's clock right?)"
        )
    return None


def certificate_problem(
    folder: Path,
    name: str,
    ca: x509.Certificate,
    now: datetime.datetime,
    host: str | None = None,
) -> str | None:
    """Why TLS would refuse node ``name``'s certificate, or None: unreadable, expired, not
    valid yet, signed by another CA, made out to another name, its key not its own, or
    (``host``) not valid for the host the others connect to."""
    files = node_files(folder, name)
    try:
        cert = x509.load_pem_x509_certificate(files.cert.read_bytes())
        key = serialization.load_pem_private_key(files.key.read_bytes(), None)
    except (OSError, ValueError, TypeError) as exc:
        return f"{name}'s certificate or key cannot be read: {exc}"
    problem = _validity(name, cert, now)
    if problem:
        return problem
    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, InvalidSignature):
        return f"{name}'s certificate is signed by another CA ({cert.issuer.rfc4514_string()})"
    names = [a.value for a in cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)]
    if names != [name]:
        return f"{name}'s certificate is made out to {', '.join(map(str, names)) or 'no name'}"
    if key.public_key().public_bytes(*PUBLIC) != cert.public_key().public_bytes(*PUBLIC):
        return f"{name}'s key is not the one of its certificate"
    if host is not None and not _names_host(cert, host):
        return f"{name}'s certificate is not valid for {host} (deploy.secure init --host)"
    return None


PUBLIC = (serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo)


def _names_host(cert: x509.Certificate, host: str) -> bool:
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except x509.ExtensionNotFound:
        return False
    try:
        return ipaddress.ip_address(host.strip("[]")) in san.get_values_for_type(x509.IPAddress)
    except ValueError:
        return host.lower() in (n.lower() for n in san.get_values_for_type(x509.DNSName))


def add_profile_options(parser: argparse.ArgumentParser) -> None:
    """--profile, --secure-dir and --auth, for the launcher."""
    group = parser.add_argument_group("security (docs/deployment.md)")
    group.add_argument(
        "--profile",
        choices=("plain", "secure"),
        default="plain",
        help="secure: every link mutual TLS (or --auth usrpwd), the world enforcing access "
        "control by node (default plain: TCP, no authentication)",
    )
    group.add_argument(
        "--secure-dir",
        type=Path,
        default=None,
        metavar="DIR",
        help="keys made by 'python -m deploy.secure init DIR' (default: new ones in "
        "runs/<run>.logs/secure/)",
    )
    group.add_argument(
        "--auth",
        choices=AUTHS,
        default="mtls",
        help="secure profile: mtls (TLS links, nodes known by certificate) or usrpwd "
        "(TCP links, nodes known by user/password; not encrypted) (default mtls)",
    )


def describe(folder: Path) -> list[str]:
    """One line per file of the folder: mode and path (what 'show' prints)."""
    folder = Path(folder)
    lines = []
    for path in sorted(p for p in folder.rglob("*") if p.is_file()):
        mode = path.stat().st_mode & 0o777
        extra = ""
        if path.name in ("cert.pem", "ca.pem"):
            cert = x509.load_pem_x509_certificate(path.read_bytes())
            cn = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value
            extra = f"  CN={cn} until {cert.not_valid_after_utc:%Y-%m-%d}"
        lines.append(f"{mode:04o} {path.relative_to(folder)}{extra}")
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m deploy.secure",
        description="Keys of the secure profile: a private CA, a certificate and key per "
        "node, usrpwd passwords. See docs/deployment.md.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    p_init = sub.add_parser("init", help="a new CA and every node of an N-agent swarm")
    p_init.add_argument("dir", type=Path)
    p_init.add_argument("--agents", type=int, required=True, metavar="N")
    p_init.add_argument(
        "--host",
        action="append",
        default=[],
        metavar="NAME_OR_IP",
        help="a name or address of the world's host that others connect to (repeatable)",
    )
    p_init.add_argument("--days", type=int, default=DEFAULT_DAYS, help="validity (default 365)")
    p_add = sub.add_parser("add", help="one more node signed by DIR's CA")
    p_add.add_argument("dir", type=Path)
    p_add.add_argument("name", help="agent-<i>, viewer-2, ... (world: its --host names too)")
    p_add.add_argument("--host", action="append", default=[], metavar="NAME_OR_IP")
    p_add.add_argument("--days", type=int, default=DEFAULT_DAYS)
    p_conf = sub.add_parser("config", help="one node's Zenoh configuration for a run")
    p_conf.add_argument("dir", type=Path)
    p_conf.add_argument("name", help="world, recorder, agent-<i>, viewer, bridge")
    p_conf.add_argument("--config", type=Path, required=True, help="the run's run.json")
    p_conf.add_argument("--auth", choices=AUTHS, default="mtls")
    p_conf.add_argument("--out", type=Path, required=True, help="the JSON5 file to write")
    p_show = sub.add_parser("show", help="list DIR's files, their modes and common names")
    p_show.add_argument("dir", type=Path)
    args = parser.parse_args(argv)
    try:
        if getattr(args, "days", 1) < 1:
            raise SecureError(f"--days must be >= 1, got {args.days}")
        if args.command == "init":
            names = init(args.dir, args.agents, tuple(args.host), args.days)
            print(f"{args.dir}: CA and {len(names)} nodes ({names[0]} ... {names[-1]})")
        elif args.command == "add":
            files = make_node(args.dir, args.name, tuple(args.host), args.days)
            print(f"{files.cert.parent}: {args.name}")
        elif args.command == "config":
            try:
                config = RunConfig.from_file(str(args.config))
            except RunConfigError as exc:
                raise SecureError(f"--config: {exc}") from None
            write_config(args.dir, args.name, config, args.out, args.auth)
            print(f"{args.out}: {args.name} of run {config.run_id} ({args.auth})")
        else:
            print("\n".join(describe(args.dir)))
    except SecureError as exc:
        print(f"deploy.secure: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
