"""The secrets of a split deployment: a certificate authority, the onboard link's TLS certificate,
and a password per user, written as one folder per host (``ibvs certs``).

Certificates are made with the ``cryptography`` package (no hand-written crypto): ECDSA P-256,
SHA-256, the onboard certificate naming every address the ground will dial (subject alternative
names: IPs and DNS names; the ground router verifies the name on connect). Passwords come from
:mod:`secrets` (24 random URL-safe characters).

Layout (``OUT``)::

    OUT/ca.key                 the CA's private key: keep it off both hosts
    OUT/onboard/               copy to the onboard host
        ca.pem onboard.pem onboard.key
        users.txt              user:password of the service users, ground, operator, observer (its router
                               checks them)
        robot.json5 camera.json5 vehicle.json5 detector.json5 controller.json5 supervisor.json5
        tools.json5            one credential per on-board service (least privilege) and the tools
    OUT/ground/                copy to the ground station
        ca.pem
        users.txt              user:password of operator, observer (the ground router checks them)
        ground.json5           the ground router's credentials for the link
        operator.json5 observer.json5   credentials of the operator's tools (--zenoh-config)
"""

from __future__ import annotations

import datetime
import ipaddress
import os
import secrets
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from services.common.security import HOST_CLIENTS, HOST_USERS, USERS, client_config_text

DEFAULT_HOSTS = ("127.0.0.1", "localhost")


def _write(path: Path, data: bytes, private: bool = False) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if private:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.chmod(path, 0o600)
    else:
        path.write_bytes(data)


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _san(host: str) -> x509.GeneralName:
    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        return x509.DNSName(host)


def make_secrets(out: str | Path, hosts: tuple[str, ...] | list[str] = DEFAULT_HOSTS, *,
                 days: int = 365, force: bool = False) -> Path:
    """Write the folders above; ``hosts``: the addresses / names of the onboard link."""
    out = Path(out)
    if (out / "ca.key").exists() and not force:
        raise FileExistsError(f"{out} already holds secrets (pass force to replace them)")
    if not hosts:
        raise ValueError("at least one onboard host address or name is needed")
    now = datetime.datetime.now(datetime.UTC)
    start, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=days)

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "aerial-ibvs deployment CA")])
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name)
          .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
          .not_valid_before(start).not_valid_after(end)
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False,
                                       key_encipherment=False, data_encipherment=False, key_agreement=False,
                                       key_cert_sign=True, crl_sign=True, encipher_only=False,
                                       decipher_only=False), critical=True)
          .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), critical=False)
          .sign(ca_key, hashes.SHA256()))

    key = ec.generate_private_key(ec.SECP256R1())
    cert = (x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "onboard")]))
            .issuer_name(ca_name).public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(start).not_valid_after(end)
            .add_extension(x509.SubjectAlternativeName([_san(h) for h in hosts]), critical=False)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH]), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
                           critical=False)
            .sign(ca_key, hashes.SHA256()))

    passwords = {u: secrets.token_urlsafe(18) for u in USERS}
    ca_pem = ca.public_bytes(serialization.Encoding.PEM)
    _write(out / "ca.key", _key_pem(ca_key), private=True)
    for host in ("onboard", "ground"):
        d = out / host
        _write(d / "ca.pem", ca_pem)
        _write(d / "users.txt", "".join(f"{u}:{passwords[u]}\n" for u in HOST_USERS[host]).encode(),
               private=True)
        for u in HOST_CLIENTS[host]:
            _write(d / f"{u}.json5", client_config_text(u, passwords[u]).encode(), private=True)
    _write(out / "onboard" / "onboard.pem", cert.public_bytes(serialization.Encoding.PEM))
    _write(out / "onboard" / "onboard.key", _key_pem(key), private=True)
    return out
