"""Certificates of the OPC UA link: the server's own certificate, its trust list, client certificates.

``--pki DIR`` of the stand-in's server::

    DIR/own/cert.der    the server certificate (self-signed, RSA 2048, SHA-256, 1 year),
    DIR/own/key.pem     its private key (mode 0600); both created on the first start
    DIR/trusted/        client certificates (DER or PEM) the server trusts; any other
                        client certificate is refused (BadCertificateUntrusted)

A client certificate's subject alternative name carries its application URI; the
validator checks it against the URI the client announces, its validity period, key
usage, client-auth extended key usage, and that it is in ``DIR/trusted/`` (re-read on
every new session, so a certificate copied there needs no restart).
"""

from __future__ import annotations

import os
import socket
from pathlib import Path

from twin.errors import ParameterError

SERVER_URI = "urn:servotwin:standin"
CLIENT_URI = "urn:servotwin:twin"


def pki_paths(pki: Path) -> dict[str, Path]:
    """The files and folders of a PKI folder: ``cert``, ``key``, ``trusted``."""
    pki = Path(pki)
    return {"cert": pki / "own" / "cert.der", "key": pki / "own" / "key.pem", "trusted": pki / "trusted"}


def _write_cert_and_key(cert_path: Path, key_path: Path, uri: str, *, server: bool, common_name: str) -> None:
    from cryptography import x509
    from cryptography.hazmat.primitives.serialization import Encoding
    from cryptography.x509.oid import ExtendedKeyUsageOID

    from asyncua.crypto.cert_gen import dump_private_key_as_pem, generate_private_key, generate_self_signed_app_certificate

    key = generate_private_key()
    host = socket.gethostname()
    names = [x509.UniformResourceIdentifier(uri), x509.DNSName(host), x509.DNSName("localhost")]
    use = [ExtendedKeyUsageOID.SERVER_AUTH if server else ExtendedKeyUsageOID.CLIENT_AUTH]
    cert = generate_self_signed_app_certificate(key, common_name, {"organizationName": "servotwin"}, names, extended=use, days=365)
    key_path.parent.mkdir(parents=True, exist_ok=True)
    cert_path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(key_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(dump_private_key_as_pem(key))
    cert_path.write_bytes(cert.public_bytes(Encoding.DER))


def ensure_server_pki(pki: Path) -> dict[str, Path]:
    """Create ``DIR/own/cert.der`` + ``key.pem`` (first start) and ``DIR/trusted/``; returns :func:`pki_paths`.

    Raises ParameterError when ``DIR`` cannot be created or holds only one of cert / key.
    """
    p = pki_paths(pki)
    try:
        p["trusted"].mkdir(parents=True, exist_ok=True)
        if p["cert"].exists() != p["key"].exists():
            raise ParameterError(f"--pki {pki}: {p['cert']} and {p['key']} must both exist or both be absent "
                                 "(remove the other to create a new server certificate)")
        if not p["cert"].exists():
            _write_cert_and_key(p["cert"], p["key"], SERVER_URI, server=True, common_name="servotwin stand-in")
    except OSError as exc:
        raise ParameterError(f"--pki {pki}: cannot create the server certificate there ({exc.strerror or exc}); "
                             "name a folder you can write") from None
    return p


def make_client_certificate(cert_path: Path, key_path: Path, uri: str = CLIENT_URI) -> None:
    """Write a self-signed client certificate (DER) and its key (PEM, 0600) with application URI ``uri``."""
    _write_cert_and_key(Path(cert_path), Path(key_path), uri, server=False, common_name="servotwin twin")


def certificate_uri(cert_path: Path) -> str:
    """The application URI (first URI subject alternative name) of a DER or PEM certificate."""
    from cryptography import x509

    data = Path(cert_path).read_bytes()
    try:
        cert = x509.load_pem_x509_certificate(data) if data.startswith(b"-----") else x509.load_der_x509_certificate(data)
        uris = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value.get_values_for_type(
            x509.UniformResourceIdentifier)
    except (ValueError, x509.ExtensionNotFound) as exc:
        raise ParameterError(f"certificate {cert_path} is not an OPC UA application certificate "
                             f"(DER or PEM with a URI subject alternative name): {exc}") from None
    if not uris:
        raise ParameterError(f"certificate {cert_path} has no URI subject alternative name (application URI)")
    return uris[0]


def trust_list_validator(trusted: Path):
    """An asyncua certificate validator: full checks + the client certificate must be in ``trusted``
    (re-read on every new session)."""
    from asyncua.crypto.truststore import TrustStore
    from asyncua.crypto.validator import CertificateValidator, CertificateValidatorOptions

    store = TrustStore([Path(trusted)], [])
    check = CertificateValidator(CertificateValidatorOptions.TRUSTED_VALIDATION
                                 | CertificateValidatorOptions.PEER_CLIENT, store)

    async def validate(cert, app_description) -> None:
        await store.load_trust()
        await check.validate(cert, app_description)

    return validate


__all__ = ["SERVER_URI", "CLIENT_URI", "pki_paths", "ensure_server_pki", "make_client_certificate",
           "certificate_uri", "trust_list_validator"]
