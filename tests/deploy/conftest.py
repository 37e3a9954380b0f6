"""Fixtures of the deployment tests: a throwaway PKI made with the shipped script."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
MAKE_CERTS = ROOT / "deploy" / "tls" / "make_certs.sh"
LOOPBACK = "127.0.0.1"


@pytest.fixture(scope="session")
def pki(tmp_path_factory) -> Path:
    """CA + actor (SAN IP:127.0.0.1) + sensor-1/2/9 + an impostor, and a self-signed rogue."""
    if shutil.which("openssl") is None:
        if os.environ.get("CI") == "true":
            pytest.fail("CI must run the TLS tests: openssl is not installed")
        pytest.skip("openssl is not installed (apt-get install -y openssl)")
    d = tmp_path_factory.mktemp("pki")
    names = [f"actor=IP:{LOOPBACK}", "sensor-1", "sensor-2", "sensor-9", f"impostor=IP:{LOOPBACK}"]
    subprocess.run(["bash", str(MAKE_CERTS), "-d", "2", str(d), *names], check=True,
                   capture_output=True, timeout=60)
    # Not from the CA: self-signed, and it even claims a legitimate Sensor's name.
    subprocess.run(
        ["openssl", "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256",
         "-nodes", "-days", "2", "-subj", "/CN=sensor-1", "-addext",
         f"subjectAltName=DNS:sensor-1,IP:{LOOPBACK}", "-keyout", str(d / "rogue.key"),
         "-out", str(d / "rogue.crt")],
        check=True, capture_output=True, timeout=60,
    )
    return d
