"""Certificates, TLS with mutual authentication, and the world's access control, with real
Zenoh sessions over loopback (services/security.py)."""

from __future__ import annotations

import json
import stat
import time
from pathlib import Path

import pytest
import zenoh
from cryptography import x509

from flowform_cli.cosim import free_port
from flowform_cli.main import main
from flowform_services.bus import zenoh_config
from flowform_services.security import Certs, SecurityError, access_control, issue, participants

RUN = "acl"
P = f"flowform/{RUN}"


@pytest.fixture(scope="module")
def certs(tmp_path_factory) -> Certs:
    directory = tmp_path_factory.mktemp("certs")
    names = [*participants(4, groups=[[2], [3, 4]], any_follower=True)]
    issue(directory, names)
    return Certs(directory)


def test_certs_names_each_participant_and_keeps_keys_private(tmp_path, capsys):
    assert main(["certs", str(tmp_path / "c"), "--followers", "3", "--host", "192.0.2.1"]) == 0
    folder = tmp_path / "c"
    names = (folder / "participants.txt").read_text().split()
    assert names == ["world", "logger", "leader", "follower-2", "follower-3", "follower-4", "viewer", "operator"]
    ca = x509.load_pem_x509_certificate((folder / "ca.crt").read_bytes())
    for name in names:
        cert = x509.load_pem_x509_certificate((folder / f"{name}.crt").read_bytes())
        assert cert.subject.get_attributes_for_oid(x509.NameOID.COMMON_NAME)[0].value == name
        cert.verify_directly_issued_by(ca)
        assert stat.S_IMODE((folder / f"{name}.key").stat().st_mode) == 0o600
    assert stat.S_IMODE((folder / "ca.key").stat().st_mode) == 0o600
    world = x509.load_pem_x509_certificate((folder / "world.crt").read_bytes())
    alt = world.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert {str(a) for a in alt.get_values_for_type(x509.IPAddress)} == {"127.0.0.1", "192.0.2.1"}
    assert set(alt.get_values_for_type(x509.DNSName)) == {"world", "localhost"}
    # a folder that holds a CA is never overwritten; bad flags are one line, exit 2
    assert main(["certs", str(folder)]) == 2
    assert "already holds a CA" in capsys.readouterr().err
    assert main(["certs", str(tmp_path / "d"), "--host", "no/such host"]) == 2
    assert main(["certs", str(tmp_path / "e"), "--followers", "2", "--follower-groups", "3"]) == 2
    groups = tmp_path / "g"
    assert main(["certs", str(groups), "--followers", "5", "--follower-groups", "2", "--any-follower"]) == 0
    assert (groups / "participants.txt").read_text().split()[3:6] == ["followers-2-4", "followers-5-6", "follower"]


def test_every_endpoint_must_be_tls_with_certificates(certs):
    with pytest.raises(SecurityError, match="tls/HOST:PORT"):
        zenoh_config("client", connect=["tcp/127.0.0.1:7447"], certs=certs, identity="leader")
    with pytest.raises(SecurityError, match=r"no .*follower-9\.crt"):
        zenoh_config("client", connect=["tls/127.0.0.1:7447"], certs=certs, identity="follower-9")


def test_a_service_without_its_certificate_is_one_line_exit_2(tmp_path, certs, capfd):
    from flowform_services import leader, world

    issue(tmp_path / "c", ["world", "logger"])
    assert leader.main(["--certs", str(tmp_path / "c"), "--connect", "tls/127.0.0.1:1", "--startup-timeout", "1"]) == 2
    err = capfd.readouterr().err.strip()
    assert err.startswith("leader: no ") and "leader.crt" in err and len(err.splitlines()) == 1
    scenario = Path(__file__).resolve().parents[1] / "scenarios" / "paper.yaml"
    assert world.main(["--scenario", str(scenario), "--certs", str(certs.directory),
                       "--listen", "tcp/127.0.0.1:7447"]) == 2
    assert "every endpoint is tls/" in capfd.readouterr().err


#: What each certificate may do, written out by hand (not derived from security.py): the keys
#: (under flowform/<run>/) it may put on, the control keys it may ask, whether it may answer
#: the claim, the liveliness tokens it may declare.
PUTS = {"logger": {"control/logged"}, "leader": {"robot/1/out"}, "follower-2": {"robot/2/out"},
        "followers-3-4": {"robot/3-4/out"}, "follower": {"robot/2/out", "robot/3/out", "robot/3-4/out"},
        "viewer": set(), "operator": set(), "world": set()}
ASKS = {"operator": {"formation"}, "follower": {"scenario", "claim"}, "world": set()}
TOKENS = {"logger": {"logger"}, "leader": {"leader"}, "follower-2": {"follower-2"}, "followers-3-4": {"followers-3-4"},
          "follower": {"follower-2", "follower-3", "followers-3-4"}, "viewer": {"viewer"}}
READS = {"logger": {"world/log", "control/shutdown"}, "viewer": {"world/log", "control/shutdown"},
         "leader": {"world/to/1", "control/shutdown"}, "follower-2": {"world/to/2", "control/shutdown"},
         "followers-3-4": {"world/to/3-4", "control/shutdown"},
         "follower": {"world/to/2", "world/to/3-4", "control/shutdown"}, "operator": set(), "world": set()}
READ_STREAMS = ["world/log", "world/to/1", "world/to/2", "world/to/3-4", "robot/2/out", "control/shutdown",
                "control/logged"]
STREAMS = ["world/log", "world/to/1", "world/to/2", "robot/1/out", "robot/2/out", "robot/3/out", "robot/3-4/out",
           "control/shutdown", "control/logged", "control/scenario", "control/claim", "control/formation"]
SERVICES = ["world", "logger", "leader", "viewer", "follower-2", "follower-3", "followers-3-4"]


def test_access_control_lets_each_participant_only_its_own_keys(certs):
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    router = zenoh.open(zenoh_config("router", listen=[endpoint], certs=certs, identity="world", run_id=RUN))
    received: list[str] = []
    tokens: list[str] = []
    entities = [router.declare_subscriber(f"{P}/**", lambda s: received.append(str(s.key_expr)[len(P) + 1:])),
                router.liveliness().declare_subscriber(f"{P}/alive/*", lambda s: tokens.append(
                    str(s.key_expr).rpartition("/")[2]) if s.kind == zenoh.SampleKind.PUT else None)]
    for name in ("scenario", "claim", "formation"):
        entities.append(router.declare_queryable(f"{P}/control/{name}",
                                                 lambda q, n=name: q.reply(f"{P}/control/{n}", n.encode())))
    try:
        for name in PUTS:
            received.clear()
            tokens.clear()
            client = zenoh.open(zenoh_config("client", connect=[endpoint], certs=certs, identity=name))
            try:
                read: list[str] = []
                readers = [client.declare_subscriber(f"{P}/{stream}", lambda s, got=read: got.append(
                    str(s.key_expr)[len(P) + 1:])) for stream in READ_STREAMS]
                time.sleep(0.3)
                for stream in READ_STREAMS:  # what the world sends: who may receive it
                    router.put(f"{P}/{stream}", b"world")
                time.sleep(0.3)
                for reader in readers:
                    reader.undeclare()
                assert set(read) == READS[name], name
                received.clear()  # the router's own puts above
                for stream in STREAMS:
                    client.put(f"{P}/{stream}", b"forged")
                client.put("flowform/other-run/robot/1/out", b"forged")  # another run's keys: nothing
                held = [client.liveliness().declare_token(f"{P}/alive/{s}") for s in SERVICES]
                answers = set()
                for ask in ("scenario", "claim", "formation"):
                    answers |= {r.ok.payload.to_bytes().decode() for r in client.get(f"{P}/control/{ask}", timeout=0.5)
                                if r.ok is not None}
                time.sleep(0.3)
                assert set(received) == PUTS[name], name
                assert answers == ASKS.get(name, {"scenario"}), name
                assert set(tokens) == TOKENS.get(name, set()), name
                for token in held:
                    token.undeclare()
            finally:
                client.close()
    finally:
        for entity in entities:
            entity.undeclare()
        router.close()


def test_no_certificate_or_another_ca_cannot_open_a_link(tmp_path, certs):
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    # 127.0.0.2 reaches the same router, by an address its certificate does not name
    router = zenoh.open(zenoh_config("router", listen=[endpoint, f"tls/127.0.0.2:{port}"], certs=certs,
                                     identity="world", run_id=RUN))
    try:
        config = zenoh_config("client", connect=[endpoint])  # trusts the run's CA, shows no certificate
        config.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(certs.path("ca", "crt"))))
        with pytest.raises(zenoh.ZError):
            zenoh.open(config)
        with pytest.raises(zenoh.ZError):  # plain TCP to the TLS port
            zenoh.open(zenoh_config("client", connect=[f"tcp/127.0.0.1:{port}"]))
        issue(tmp_path / "other", ["follower-2"])  # the right name from another CA
        with pytest.raises(zenoh.ZError):
            zenoh.open(zenoh_config("client", connect=[endpoint], certs=Certs(tmp_path / "other"),
                                    identity="follower-2"))
        # the right CA and certificate, but a world whose name is not in the certificate
        with pytest.raises(zenoh.ZError):
            zenoh.open(zenoh_config("client", connect=[f"tls/127.0.0.2:{port}"], certs=certs, identity="leader"))
        zenoh.open(zenoh_config("client", connect=[endpoint], certs=certs, identity="leader")).close()
    finally:
        router.close()


def test_the_access_control_names_only_the_participants_issued():
    acl = access_control("r", ["logger", "leader"])
    assert acl["default_permission"] == "deny" and acl["enabled"]
    assert [s["cert_common_names"] for s in acl["subjects"]] == [["leader"], ["logger"]]
    assert all(r["key_exprs"][0].startswith("flowform/r/") for r in acl["rules"])
