"""Authenticated, authorised participants: a local CA, one certificate per participant, TLS with
mutual authentication on every Zenoh link, and the world's access control.

A certificate folder (``flowform certs DIR``) holds:

- ``ca.crt`` (and ``ca.key``, needed only to issue more certificates: keep it off the hosts);
- ``<name>.crt`` / ``<name>.key`` for every participant, its common name (CN) being ``<name>``,
  the participant's service name (bus.py, topics.service_name): ``world``, ``logger``,
  ``leader``, ``follower-<i>``, ``followers-<a>-<b>`` (a group), ``follower`` (any follower:
  scaled compose replicas, which claim their index at start-up), ``viewer`` and ``operator``
  (``flowform formation``);
- ``participants.txt``: the names issued, one a line; the world authorises exactly these.

Every link is TLS: the world, a Zenoh router, listens only on ``tls/`` endpoints and asks each
client for a certificate of the run's CA (``enable_mtls``); each client checks that the
world's certificate is of that CA and names the host it connects to (``verify_name_on_connect``:
the world's certificate carries the host names and addresses given to ``flowform certs
--host``).  A session without a certificate, or with one of another CA, cannot open a link.

Access control runs in the world's router, the one place every message passes (clients talk
only to it).  Its subjects are the certificates' common names; the default is deny; each
participant may, on ingress, only what its role needs (:func:`ingress_rules`): the world alone
publishes on its keys (it is the router itself, so none of its keys is granted to a client),
robot i alone on ``/robot/i/out`` (a group on its own ``/robot/a-b/out``), the logger alone
acknowledges (``control/logged``), the operator only asks ``control/formation``.  Everything
the router sends out on the run's keys (egress) is allowed: what a client may receive is
already bounded by what it may subscribe to and ask.  The keys are the run's
(``flowform/<run_id>/...``), so a certificate grants nothing in another run.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from flowform_protocol import topics
from flowform_protocol.topics import key_expr

CA = "ca"
WORLD = "world"
LOGGER = "logger"
VIEWER = "viewer"
OPERATOR = "operator"
ANY_FOLLOWER = "follower"
MANIFEST = "participants.txt"
#: Host names and addresses the world's certificate names unless ``--host`` is given: the
#: loopback, and ``world``, its compose service name.
DEFAULT_WORLD_HOSTS = ("world", "localhost", "127.0.0.1")
#: Days a certificate is valid (``flowform certs --days``).
DEFAULT_DAYS = 365


class SecurityError(Exception):
    """Certificates missing, unreadable or not fit for the run (one line, names the file)."""


# -- who may do what -------------------------------------------------------------------------
def is_participant(name: str) -> bool:
    """Whether ``name`` is a participant the project knows (module docstring)."""
    return name in (WORLD, LOGGER, VIEWER, OPERATOR, ANY_FOLLOWER) or topics.robots_of_service(name) is not None


def participants(n_robots: int, groups: list[list[int]] | None = None, any_follower: bool = False) -> list[str]:
    """The participants of a run of ``n_robots``: the world, the logger, the leader, one
    follower per robot (or one name per group of ``groups``), ``follower`` if ``any_follower``
    (scaled replicas), the viewer and the operator."""
    followers = groups if groups is not None else [[i] for i in range(2, n_robots + 1)]
    names = [WORLD, LOGGER, "leader"] + [topics.group_service_name(g) for g in followers if g]
    return names + ([ANY_FOLLOWER] if any_follower else []) + [VIEWER, OPERATOR]


def _rule(messages: list[str], keys: list[str], permission: str = "allow") -> dict[str, Any]:
    return {"messages": messages, "key_exprs": keys, "permission": permission}


def ingress_rules(name: str, run_id: str) -> list[dict[str, Any]]:
    """What participant ``name`` may send to the world's router in run ``run_id`` (rules of
    Zenoh's access control, without ids): nothing it is not granted here."""
    def k(stream: str) -> str:
        return key_expr(run_id, stream)

    if name == OPERATOR:
        return [_rule(["query"], [k("/control/formation")])]
    if name == WORLD:  # the world is the router: a client holding its certificate gets nothing
        return []
    # every other client: the scenario, the shutdown, who is alive, its own liveliness token
    common = [_rule(["query"], [k("/control/scenario")]),
              _rule(["declare_subscriber"], [k("/control/shutdown")]),
              _rule(["declare_liveliness_subscriber", "liveliness_query"], [k("/alive/**")])]
    if name in (LOGGER, VIEWER):
        own = [_rule(["declare_subscriber"], [k(topics.WORLD_LOG)]),
               _rule(["liveliness_token"], [k(f"/alive/{name}")])]
        return common + own + ([_rule(["put"], [k("/control/logged")])] if name == LOGGER else [])
    if name == ANY_FOLLOWER:  # a replica claims its index, then runs as follower-<i> (or a group)
        return common + [
            _rule(["query"], [k("/control/claim")]),
            _rule(["declare_subscriber"], [k(topics.robot_input("*"))]),
            _rule(["put"], [k(topics.robot_output("*"))]),
            _rule(["liveliness_token"], [k("/alive/*")]),
            # ... but never the leader's keys, nor a token of the world, logger, leader or viewer
            _rule(["declare_subscriber"], [k(topics.robot_input(1))], "deny"),
            _rule(["put"], [k(topics.robot_output(1))], "deny"),
            _rule(["liveliness_token"], [k(f"/alive/{n}") for n in (WORLD, LOGGER, "leader", VIEWER, OPERATOR)],
                  "deny")]
    robots = topics.robots_of_service(name)
    if robots is None:
        raise SecurityError(f"'{name}' is not a participant of a run (world, logger, leader, follower-<i>, "
                            "followers-<a>-<b>, follower, viewer, operator)")
    stream = topics.group_stream(robots)
    return common + [_rule(["declare_subscriber"], [k(topics.robot_input(stream))]),
                     _rule(["put"], [k(topics.robot_output(stream))]),
                     _rule(["liveliness_token"], [k(f"/alive/{name}")])]


#: Every message kind of Zenoh's access control: what the router may send out on the run's keys.
ALL_MESSAGES = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                "liveliness_token", "liveliness_query", "declare_liveliness_subscriber"]


def access_control(run_id: str, names: list[str]) -> dict[str, Any]:
    """The world's ``access_control`` configuration for participants ``names`` in ``run_id``."""
    rules, subjects, policies = [], [], []
    egress = {"id": "egress", "messages": ALL_MESSAGES, "flows": ["egress"], "permission": "allow",
              "key_exprs": [key_expr(run_id, "/**")]}
    rules.append(egress)
    for n, name in enumerate(sorted(set(names))):
        subject = f"s{n}"
        subjects.append({"id": subject, "cert_common_names": [name]})
        ids = ["egress"]
        for r, rule in enumerate(ingress_rules(name, run_id)):
            rules.append({"id": f"{subject}-{r}", "flows": ["ingress"], **rule})
            ids.append(f"{subject}-{r}")
        policies.append({"id": f"p{n}", "rules": ids, "subjects": [subject]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


# -- certificates on disk --------------------------------------------------------------------
@dataclass(frozen=True)
class Certs:
    """A certificate folder, as one participant uses it."""

    directory: Path

    def path(self, name: str, suffix: str) -> Path:
        return self.directory / f"{name}.{suffix}"

    def names(self) -> list[str]:
        """The participants issued (participants.txt), each checked."""
        manifest = self.directory / MANIFEST
        try:
            names = manifest.read_text(encoding="utf-8").split()
        except (OSError, UnicodeDecodeError) as exc:
            raise SecurityError(f"cannot read {manifest}: {getattr(exc, 'strerror', None) or exc} "
                                "(make the folder with `flowform certs DIR`)") from None
        for name in names:
            if not is_participant(name):
                raise SecurityError(f"{manifest}: '{name[:40]}' is not a participant of a run")
        return names

    def require(self, name: str) -> tuple[Path, Path, Path]:
        """(CA certificate, ``name``'s certificate, its key), each an existing file."""
        files = (self.path(CA, "crt"), self.path(name, "crt"), self.path(name, "key"))
        if not files[0].is_file():
            raise SecurityError(f"no {files[0]}: make the folder with `flowform certs {self.directory}`")
        for path in files[1:]:
            if not path.is_file():
                raise SecurityError(f"no {path}: `flowform certs {self.directory}` issues a certificate for "
                                    f"'{name}' (see its --followers, --follower-groups, --any-follower)")
        return files

    def apply(self, config: Any, name: str, mode: str, run_id: str) -> None:
        """TLS with mutual authentication on ``config`` (a zenoh.Config) as participant ``name``;
        for the router (``mode == "router"``) also the access control of the participants issued."""
        ca, cert, key = (str(p.resolve()) for p in self.require(name))
        side = "listen" if mode == "router" else "connect"
        tls = {"root_ca_certificate": ca, f"{side}_certificate": cert, f"{side}_private_key": key,
               "enable_mtls": True, "verify_name_on_connect": True}
        for option, value in tls.items():
            config.insert_json5(f"transport/link/tls/{option}", json.dumps(value))
        if mode == "router":
            config.insert_json5("access_control", json.dumps(access_control(run_id, self.names())))


def check_endpoints(endpoints: list[str], flag: str) -> None:
    """With certificates, every endpoint must be ``tls/``: a plain one would be a link without
    authentication."""
    for endpoint in endpoints:
        if not endpoint.startswith("tls/"):
            raise SecurityError(f"{flag} {endpoint}: with certificates every endpoint is tls/HOST:PORT")


def certs_from(directory: str | os.PathLike[str] | None) -> Certs | None:
    """The certificate folder of ``--certs`` / FLOWFORM_CERTS, or None (no TLS)."""
    return Certs(Path(directory)) if directory else None


# -- issuing ---------------------------------------------------------------------------------
def issue(directory: Path, names: list[str], hosts: list[str] | tuple[str, ...] = DEFAULT_WORLD_HOSTS,
          days: int = DEFAULT_DAYS) -> list[Path]:
    """A new CA in ``directory`` and a certificate for each of ``names`` (the world's names
    ``hosts``); keys are written 0600.  Refuses a folder that already holds a CA.  The
    written files, in order."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    for name in names:
        if not is_participant(name):
            raise SecurityError(f"'{name[:40]}' is not a participant of a run")
    if (directory / f"{CA}.crt").exists():
        raise SecurityError(f"{directory} already holds a CA ({CA}.crt): give another folder")
    directory.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.UTC)
    start, end = now - datetime.timedelta(hours=1), now + datetime.timedelta(days=days)
    written: list[Path] = []

    def save_key(name: str, key: ec.EllipticCurvePrivateKey) -> None:
        path = directory / f"{name}.key"
        data = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                 serialization.NoEncryption())
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.chmod(path, 0o600)  # whatever the umask, and if the file existed
        written.append(path)

    def save_cert(name: str, cert: x509.Certificate) -> None:
        path = directory / f"{name}.crt"
        path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        written.append(path)

    def subject(name: str) -> x509.Name:
        return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "flowform"),
                          x509.NameAttribute(NameOID.COMMON_NAME, name)])

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = subject("flowform run CA")
    ca_cert = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name)
               .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
               .not_valid_before(start).not_valid_after(end)
               .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
               .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False, key_encipherment=False,
                                            data_encipherment=False, key_agreement=False, key_cert_sign=True,
                                            crl_sign=True, encipher_only=False, decipher_only=False), critical=True)
               .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), critical=False)
               .sign(ca_key, hashes.SHA256()))
    save_key(CA, ca_key)
    save_cert(CA, ca_cert)
    ca_ski = ca_cert.extensions.get_extension_for_class(x509.SubjectKeyIdentifier).value
    for name in names:
        key = ec.generate_private_key(ec.SECP256R1())
        alt: list[x509.GeneralName] = [x509.DNSName(name)]
        if name == WORLD:
            alt = [_general_name(h) for h in hosts]
        cert = (x509.CertificateBuilder().subject_name(subject(name)).issuer_name(ca_name)
                .public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(start).not_valid_after(end)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False, key_encipherment=False,
                                             data_encipherment=False, key_agreement=False, key_cert_sign=False,
                                             crl_sign=False, encipher_only=False, decipher_only=False), critical=True)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                      ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
                .add_extension(x509.SubjectAlternativeName(alt), critical=False)
                .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
                .add_extension(x509.AuthorityKeyIdentifier.from_issuer_subject_key_identifier(ca_ski), critical=False)
                .sign(ca_key, hashes.SHA256()))
        save_key(name, key)
        save_cert(name, cert)
    manifest = directory / MANIFEST
    manifest.write_text("".join(f"{name}\n" for name in names))
    written.append(manifest)
    return written


def _general_name(host: str) -> Any:
    from cryptography import x509

    try:
        return x509.IPAddress(ipaddress.ip_address(host.strip("[]")))
    except ValueError:
        if not host or len(host) > 253 or not all(c.isalnum() or c in "-." for c in host):
            raise SecurityError(f"--host '{host[:60]}' is neither an IP address nor a host name") from None
        return x509.DNSName(host)
