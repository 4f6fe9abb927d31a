"""`fleet certs`: a certificate set for a fleet that runs its bus over mutual TLS.

One certificate authority per fleet, then one key and CA-signed certificate per process
identity; the identity is the certificate's common name, which the coordinator's
access-control list (``fleet.coordinator.access``) matches:

    coordinator   the router (listens)            sim         the simulator
    supervisor    `fleet up` following progress   viewer      the Rerun feed
    robot_<k>     the agent of robot_<k>

Files in the directory: ``ca.pem`` (give it to every process), ``ca.key`` (keep it off
the robots: whoever holds it can mint identities), ``<identity>.pem`` and
``<identity>.key`` (each process gets only its own).  Certificates name ``localhost``
and 127.0.0.1, plus the ``hosts`` given, as the addresses they may be reached at.

Made with the ``openssl`` command (OpenSSL 1.1.1 or newer), ECDSA P-256 keys.
"""

from __future__ import annotations

import ipaddress
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from fleet.bus import ROLES

CA_DAYS = 3650
CERT_DAYS = 825


class CertError(RuntimeError):
    """A certificate set that cannot be made; the text says why."""


def fleet_identities(robots: list[str]) -> list[str]:
    """Every identity a fleet with these robots needs."""
    return [*ROLES, *robots]


def _subject_alt_names(hosts: list[str]) -> str:
    names = ["DNS:localhost", "IP:127.0.0.1"]
    for h in hosts:
        try:
            ipaddress.ip_address(h)
            names.append(f"IP:{h}")
        except ValueError:
            names.append(f"DNS:{h}")
    return ",".join(dict.fromkeys(names))


def _openssl(*args: str) -> None:
    exe = shutil.which("openssl")
    if exe is None:
        raise CertError("the openssl command is not installed; install it (e.g. "
                        "apt install openssl) and run fleet certs again")
    done = subprocess.run([exe, *args], capture_output=True, text=True)
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["no message"])[-1]
        raise CertError(f"openssl {args[0]} failed: {last}")


def make_certs(directory: Path, identities: list[str], hosts: list[str] | None = None,
               fleet: str = "fleet") -> list[Path]:
    """Write a CA and a certificate per identity into ``directory``; the CA is made
    only when ``ca.pem`` is not there yet, so identities can be added later.  Returns
    the certificates written."""
    bad = [i for i in identities if not i or not all(c.isalnum() or c in "_-" for c in i)]
    if bad:
        raise CertError(f"identity {bad[0]!r} must be letters, digits, '_' or '-'")
    directory.mkdir(parents=True, exist_ok=True)
    ca, ca_key = directory / "ca.pem", directory / "ca.key"
    if ca.exists() != ca_key.exists():
        raise CertError(f"{directory} has only one of ca.pem and ca.key: remove it or "
                        "give another directory")
    if not ca.exists():
        _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1",
                 "-nodes", "-keyout", str(ca_key), "-out", str(ca), "-days", str(CA_DAYS),
                 "-subj", f"/CN={fleet} fleet CA", "-addext", "basicConstraints=critical,CA:TRUE",
                 "-addext", "keyUsage=critical,keyCertSign,cRLSign")
        os.chmod(ca_key, 0o600)
    written = []
    with tempfile.TemporaryDirectory() as tmp:
        ext = Path(tmp) / "ext.cnf"
        ext.write_text(f"subjectAltName={_subject_alt_names(hosts or [])}\n"
                       "basicConstraints=critical,CA:FALSE\n"
                       "keyUsage=critical,digitalSignature\n"
                       "extendedKeyUsage=serverAuth,clientAuth\n")
        for ident in identities:
            key, cert, csr = directory / f"{ident}.key", directory / f"{ident}.pem", \
                Path(tmp) / f"{ident}.csr"
            _openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1",
                     "-nodes", "-keyout", str(key), "-out", str(csr), "-subj", f"/CN={ident}")
            os.chmod(key, 0o600)
            _openssl("x509", "-req", "-in", str(csr), "-CA", str(ca), "-CAkey", str(ca_key),
                     "-set_serial", str(int.from_bytes(os.urandom(12), "big")), "-out",
                     str(cert), "-days", str(CERT_DAYS), "-extfile", str(ext))
            written.append(cert)
    return written
