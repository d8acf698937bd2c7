"""A lab router with mutual TLS (issue 14 item 4): the shipped example configs, tested on loopback.

Certificates are made here with ``openssl`` (a lab CA, the router's certificate for
``localhost``/127.0.0.1, a waist host's and a viewer's client certificates, and one from another
CA). The router runs ``systemd/lab/zenohd-tls.json5``, a real ``limbd run`` connects with
``[zenoh] config_file`` = ``systemd/lab/limbd-tls.json5``; only the certificate paths and the port
are rewritten. A client with a lab certificate receives the daemon's poses through the router; a
client without a certificate, or with one another CA signed, is refused.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest
from _e2e import Daemon, free_port, processes
from _lab import Router, Tap, daemon_config

REPO = Path(__file__).resolve().parents[1]
ROUTER_TLS = REPO / "systemd" / "lab" / "zenohd-tls.json5"
HOST_TLS = REPO / "systemd" / "lab" / "limbd-tls.json5"


def _openssl(*args: str) -> None:
    exe = shutil.which("openssl")
    assert exe is not None, "openssl is needed to make the test certificates (Debian: openssl)"
    subprocess.run([exe, *args], check=True, capture_output=True, timeout=60)


def _ca(d: Path, name: str) -> tuple[Path, Path]:
    key, crt = d / f"{name}.key", d / f"{name}.crt"
    _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes", "-days", "2",
             "-subj", f"/CN={name}", "-keyout", str(key), "-out", str(crt),
             "-addext", "basicConstraints=critical,CA:TRUE", "-addext", "keyUsage=critical,keyCertSign,cRLSign")
    return key, crt


def _cert(d: Path, name: str, ca: tuple[Path, Path], *, server: bool) -> None:
    key, csr, crt, ext = d / f"{name}.key", d / f"{name}.csr", d / f"{name}.crt", d / f"{name}.ext"
    _openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes", "-subj", f"/CN={name}",
             "-keyout", str(key), "-out", str(csr))
    usage = "serverAuth" if server else "clientAuth"
    ext.write_text("basicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature\n"
                   f"extendedKeyUsage={usage}\n" + ("subjectAltName=DNS:localhost,IP:127.0.0.1\n" if server else ""))
    _openssl("x509", "-req", "-in", str(csr), "-CA", str(ca[1]), "-CAkey", str(ca[0]), "-CAcreateserial",
             "-days", "2", "-out", str(crt), "-extfile", str(ext))


def _client_config(tmp: Path, name: str, cert: str | None, ca: str = "ca") -> Path:
    """The shipped host file for ``name`` (its own certificate), or without any certificate."""
    text = HOST_TLS.read_text().replace("/etc/limbd/tls/ca.crt", str(tmp / f"{ca}.crt"))
    if cert is None:
        # a plain TLS client: it checks the router's certificate, but has none of its own to show
        text = "\n".join(line for line in text.splitlines() if "connect_certificate" not in line
                         and "connect_private_key" not in line and "enable_mtls" not in line)
    else:
        text = text.replace("/etc/limbd/tls/host.", str(tmp / f"{cert}."))
    out = tmp / f"{name}.json5"
    out.write_text(text)
    return out


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    d = tmp_path_factory.mktemp("pki")
    ca = _ca(d, "ca")
    _cert(d, "router", ca, server=True)
    _cert(d, "waist1", ca, server=False)
    _cert(d, "viewer", ca, server=False)
    _cert(d, "intruder", _ca(d, "otherca"), server=False)
    router = ROUTER_TLS.read_text().replace("/etc/zenohd/tls/", f"{d}/")
    (d / "router.json5").write_text(router)
    return d


def test_a_daemon_with_its_certificate_is_heard_through_the_mtls_router(pki, tmp_path):
    port = free_port()
    with processes() as made:
        router = Router(tmp_path, f"tls/127.0.0.1:{port}", config=pki / "router.json5")
        made.append(router)
        cfg = daemon_config(tmp_path / "waist1.toml", prefix="limbd/waist1/right_leg",
                            connect=[f"tls/localhost:{port}"], record_dir=tmp_path / "rec",
                            config_file=str(_client_config(pki, "waist1", "waist1")))
        daemon = Daemon(tmp_path, "sim:straight", listen="default", config=cfg, name="waist1")
        made.append(daemon)
        viewer = Tap(f"tls/localhost:{port}", config_file=str(_client_config(pki, "viewer", "viewer")))
        made.append(viewer)
        ok = viewer.wait_for(lambda: viewer.count("limbd/waist1/right_leg", "pose") >= 50, 180)
        assert ok, daemon.log()[-2000:]
        assert any(k == "put" for _, k in viewer.token_events("limbd/waist1/right_leg"))
        # limbd's own client, as a lab viewer runs it: discover() lists the daemon with its info
        import limbd.client

        found = limbd.client.discover(f"tls/localhost:{port}", mode="client", wait=10.0,
                                      config_file=str(_client_config(pki, "viewer2", "viewer")))
        assert [d.prefix for d in found] == ["limbd/waist1/right_leg"]
        assert found[0].info is not None and found[0].info["body"]["side"] == "right"
        rc, _ = daemon.stop()
        assert rc == 0, daemon.log()[-2000:]


@pytest.mark.parametrize("who", ["no certificate", "another CA's certificate"])
def test_a_client_without_a_lab_certificate_is_refused(pki, tmp_path, who):
    import zenoh

    port = free_port()
    with processes() as made:
        router = Router(tmp_path, f"tls/127.0.0.1:{port}", config=pki / "router.json5")
        made.append(router)
        cert = None if who == "no certificate" else "intruder"
        conf = zenoh.Config.from_file(str(_client_config(pki, "stranger", cert)))
        for key, value in (("mode", "client"), ("connect/endpoints", [f"tls/localhost:{port}"]),
                           ("listen/endpoints", []), ("scouting/multicast/enabled", False)):
            conf.insert_json5(key, json.dumps(value))
        with pytest.raises(zenoh.ZError):
            zenoh.open(conf).close()
        # ... while the same router takes a client with a lab certificate (the refusal is the cert's)
        Tap(f"tls/localhost:{port}", config_file=str(_client_config(pki, "viewer", "viewer"))).close()
