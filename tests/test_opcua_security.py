"""The OPC UA server's security rules (issue 13): off loopback no start without a
certificate (one clear line, nothing started), `cellctl opcua make-cert` and
`hash-password`, and a server that treats its address as off loopback offers only
Basic256Sha256 Sign&Encrypt, refuses a client certificate that is not in its trust list
(saving it to rejected/) and accepts it once it has been moved to trusted/."""

from __future__ import annotations

import asyncio
import socket
import stat

import pytest

from cellctl.errors import ConfigError
from controller.cli import main
from controller.config import load_config, resolve_path
from mocks.sim_commission import write_config

pytestmark = pytest.mark.timeout(120)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def config_file(tmp_path):
    return write_config(tmp_path / "cell.toml", tmp_path / "data")


def test_a_run_bound_off_loopback_without_a_certificate_is_refused_with_one_line(
        config_file, capsys):
    cfg = load_config(config_file)
    rc = main(["run", "--config", str(config_file), "--cycles", "1",
               "--opcua", "opc.tcp://0.0.0.0:48999"])
    err = capsys.readouterr().err
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("cellctl: error: ")
    for part in ("opc.tcp://0.0.0.0:48999 is not a loopback address",
                 "Basic256Sha256 Sign&Encrypt", "cellctl opcua make-cert", "server_cert.der"):
        assert part in lines[0], lines[0]
    # refused before anything started: no run log, no cycle log
    assert not resolve_path(cfg, cfg["cell"]["log_db"]).exists()
    assert not (config_file.parent / "data" / "log").exists()


def test_the_config_url_off_loopback_and_a_hand_made_setting_are_refused_too(config_file):
    from controller.opcua.server import OpcuaServer
    from controller.opcua.settings import OpcuaSettings, settings_from_config
    cfg = load_config(config_file)
    assert settings_from_config(cfg) is None          # the default: no server at all
    cfg["opcua"]["url"] = "opc.tcp://192.0.2.10:4840"
    with pytest.raises(ConfigError, match=r"opcua\.url.*not a loopback address"):
        settings_from_config(cfg)
    bare = OpcuaSettings(url="opc.tcp://0.0.0.0:4840", host="0.0.0.0", port=4840,
                         application_uri="urn:cellctl:x",
                         certificate=config_file.parent / "absent.der",
                         private_key=config_file.parent / "absent.pem", anonymous=True,
                         commands=False)
    with pytest.raises(ConfigError, match="not a loopback address.*make-cert"):
        OpcuaServer(bare, cfg).start()


def test_make_cert_writes_a_certificate_with_the_application_uri_and_an_owner_only_key(
        config_file, capsys):
    from cryptography import x509
    from controller.opcua.security import certificate_problem
    cfg = load_config(config_file)
    assert main(["opcua", "make-cert", "--config", str(config_file), "--url",
                 "opc.tcp://127.0.0.1:4840", "--host", "cell7.plant.example"]) == 0
    out = capsys.readouterr().out
    cert_path = resolve_path(cfg, cfg["opcua"]["certificate"])
    key_path = resolve_path(cfg, cfg["opcua"]["private_key"])
    assert f"certificate {cert_path}" in out and "SHA-1 thumbprint" in out
    cert = x509.load_der_x509_certificate(cert_path.read_bytes())
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert san.get_values_for_type(x509.UniformResourceIdentifier) == ["urn:cellctl:sim-cell"]
    assert "cell7.plant.example" in san.get_values_for_type(x509.DNSName)
    assert stat.S_IMODE(key_path.stat().st_mode) == 0o600
    assert certificate_problem(cert_path, key_path, "urn:cellctl:sim-cell") is None
    assert "make-cert --force" in certificate_problem(cert_path, key_path, "urn:other")
    # a second make-cert does not overwrite what clients may already trust
    assert main(["opcua", "make-cert", "--config", str(config_file)]) == 2
    assert "exists; --force replaces it" in capsys.readouterr().err


def test_hash_password_prints_a_hash_that_verifies_and_refuses_a_short_password(
        monkeypatch, capsys):
    import io
    from controller.opcua.security import verify_password
    monkeypatch.setattr("sys.stdin", io.StringIO("long-enough-1\n"))
    assert main(["opcua", "hash-password", "--stdin"]) == 0
    line = capsys.readouterr().out.strip()
    assert line.startswith('password_hash = "scrypt$')
    stored = line.split('"')[1]
    assert verify_password("long-enough-1", stored) and not verify_password("other", stored)
    monkeypatch.setattr("sys.stdin", io.StringIO("short\n"))
    assert main(["opcua", "hash-password", "--stdin"]) == 2
    assert "at least 8 characters" in capsys.readouterr().err


def test_off_loopback_only_sign_and_encrypt_is_offered_to_trusted_client_certificates(
        config_file, tmp_path, monkeypatch, capsys):
    from asyncua import Client, ua
    from asyncua.ua.uaerrors import BadCertificateUntrusted
    from asyncua.crypto.cert_gen import (dump_private_key_as_pem, generate_private_key,
                                         generate_self_signed_app_certificate)
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization
    from cryptography.x509.oid import ExtendedKeyUsageOID
    from controller.opcua import settings as settings_mod
    from controller.opcua.server import OpcuaServer
    cfg = load_config(config_file)
    port = _free_port()
    assert main(["opcua", "make-cert", "--config", str(config_file)]) == 0
    capsys.readouterr()
    # the server binds 127.0.0.1 (nothing reachable from outside) but applies the rule
    # of an address off loopback
    monkeypatch.setattr(settings_mod, "is_loopback", lambda host: False)
    s = settings_mod.settings_from_config(cfg, f"opc.tcp://127.0.0.1:{port}")
    assert s.secure_only and s.has_certificate
    client_uri = "urn:cellctl:test-client"
    key = generate_private_key()
    cert = generate_self_signed_app_certificate(
        key, "test client", {"organizationName": "cellctl tests"},
        [x509.UniformResourceIdentifier(client_uri)],
        extended=[ExtendedKeyUsageOID.CLIENT_AUTH])
    (tmp_path / "client.der").write_bytes(cert.public_bytes(serialization.Encoding.DER))
    (tmp_path / "client.pem").write_bytes(dump_private_key_as_pem(key))
    url = s.url
    clients = resolve_path(cfg, cfg["opcua"]["client_certificates"])

    async def scenario():
        probe = Client(url, timeout=10)
        endpoints = await probe.connect_and_get_server_endpoints()
        offered = {(e.SecurityPolicyUri.rsplit("#", 1)[-1], e.SecurityMode) for e in endpoints}
        plain = Client(url, timeout=10)
        with pytest.raises(ua.UaError, match="No matching endpoints"):   # none without security
            await plain.connect()
        await plain.disconnect()
        async def secure_client():
            c = Client(url, timeout=10)
            c.application_uri = client_uri
            await c.set_security_string(f"Basic256Sha256,SignAndEncrypt,"
                                        f"{tmp_path / 'client.der'},{tmp_path / 'client.pem'}")
            return c
        c = await secure_client()
        with pytest.raises(BadCertificateUntrusted):       # not in the trust list yet
            await c.connect()
        await c.disconnect()
        (rejected,) = list((clients / "rejected").glob("*.der"))
        (clients / "trusted").mkdir()
        rejected.rename(clients / "trusted" / rejected.name)   # the integrator trusts it
        async with await secure_client() as c:
            ns = await c.get_namespace_index("urn:cellctl:opcua")
            state = await c.get_node(ua.NodeId("Cell.Status.StateCurrentName", ns)).read_value()
        return offered, state
    with OpcuaServer(s, cfg):
        offered, state = asyncio.run(scenario())
    assert offered == {("Basic256Sha256", ua.MessageSecurityMode.SignAndEncrypt)}
    assert state == "Stopped"
