"""Certificates for the secure-profile tests: read one, or craft a bad one in place."""

from __future__ import annotations

import datetime

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.x509.oid import NameOID

from bus.security import ca_file, ca_key_file, node_files
from deploy import secure


def cert(path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


def forge(folder, name, *, days=(-1, 1), ca_folder=None, cn=None, hosts=None):
    """Node ``name``'s certificate replaced by a crafted one (valid from days[0] to days[1]
    from now, signed by ``ca_folder``'s CA, made out to ``cn``, for ``hosts``)."""
    ca_folder = ca_folder or folder
    ca = cert(ca_file(ca_folder))
    ca_key = serialization.load_pem_private_key(ca_key_file(ca_folder).read_bytes(), None)
    key = serialization.load_pem_private_key(node_files(folder, name).key.read_bytes(), None)
    now = datetime.datetime.now(datetime.UTC)
    hosts = hosts if hosts is not None else [name, "localhost", "127.0.0.1"]
    made = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn or name)]))
        .issuer_name(ca.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now + datetime.timedelta(days=days[0]))
        .not_valid_after(now + datetime.timedelta(days=days[1]))
        .add_extension(secure._san(hosts), False)
        .sign(ca_key, hashes.SHA256())
    )
    node_files(folder, name).cert.write_bytes(made.public_bytes(serialization.Encoding.PEM))
