"""Who may say what on the bus, across hosts: a site CA, one certificate per identity, and the
Zenoh access-control rules that each router enforces on the sessions connected to it.

Every session between hosts runs over TLS with mutual authentication, so a peer without a
certificate from the site CA cannot even connect. Each actor connects to its host's router with the
certificate of its role (its common name is the role), and that router's access control decides,
by the role, what the session may publish, serve and ask:

- every actor publishes, serves and declares its liveliness token under its own key,
  ``llmdrone/<site>/<actor>/**``, so only vision can publish observations;
- commands are queries, and only the planner may query coordsync, only coordsync the drone, and
  only an operator the planner's build key and the supply's refill keys;
- a viewer subscribes to everything and can publish or command nothing;
- an operator and a viewer may ask every actor how it is (``<actor>/health``, `llmdrone status`).

Routers trust each other (their links are mutually authenticated too): the router an actor
connects to is the one that checks it. The vehicle itself is not on the bus: the drone actor flies
it through cflib, over a Crazyradio or, for the sim, CRTP over UDP.
"""

from __future__ import annotations

import datetime
import ipaddress
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from llmdrone.actors import registry
from llmdrone.base.errors import LlmDroneError
from llmdrone.schemas import keys

OPERATOR = "operator"
VIEWER = "viewer"
CERT_DAYS = 825
_EVERYTHING = [
    "put",
    "delete",
    "declare_subscriber",
    "declare_queryable",
    "query",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
]
_LISTEN = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]


class SecurityError(LlmDroneError):
    pass


def identities() -> list[str]:
    """Every role that gets a certificate: the actors, an operator, a viewer."""
    return [*registry.NAMES, OPERATOR, VIEWER]


@dataclass(frozen=True)
class CertPaths:
    ca: Path
    cert: Path
    key: Path


def cert_paths(folder: Path, name: str) -> CertPaths:
    return CertPaths(folder / "ca.pem", folder / f"{name}.pem", folder / f"{name}.key")


def make_certs(folder: Path, routers: dict[str, list[str]], site: str) -> list[Path]:
    """A site CA, a certificate per router (valid for the addresses given) and one per identity.
    Existing files are kept: a CA is made once, and a lab hands its certificates out."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    folder.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.UTC)
    written: list[Path] = []

    def save(name: str, key: ec.EllipticCurvePrivateKey, cert: x509.Certificate) -> None:
        paths = cert_paths(folder, name)
        paths.key.write_bytes(
            key.private_bytes(
                serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
            )
        )
        paths.key.chmod(0o600)
        paths.cert.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        written.extend([paths.cert, paths.key])

    ca_paths = cert_paths(folder, "ca")
    if ca_paths.cert.exists() and ca_paths.key.exists():
        ca_key = serialization.load_pem_private_key(ca_paths.key.read_bytes(), None)
        ca_cert = x509.load_pem_x509_certificate(ca_paths.cert.read_bytes())
        if not isinstance(ca_key, ec.EllipticCurvePrivateKey):
            raise SecurityError(f"{ca_paths.key} is not an EC key that this command made")
    else:
        ca_key = ec.generate_private_key(ec.SECP256R1())
        ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"llmdrone {site} CA")])
        ca_cert = (
            x509.CertificateBuilder()
            .subject_name(ca_name)
            .issuer_name(ca_name)
            .public_key(ca_key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now)
            .not_valid_after(now + datetime.timedelta(days=CERT_DAYS))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .sign(ca_key, hashes.SHA256())
        )
        save("ca", ca_key, ca_cert)

    def issue(name: str, addresses: list[str]) -> None:
        if cert_paths(folder, name).cert.exists():
            return
        key = ec.generate_private_key(ec.SECP256R1())
        alt: list[x509.GeneralName] = [
            x509.DNSName("localhost"),
            x509.IPAddress(ipaddress.ip_address("127.0.0.1")),
        ]
        for address in addresses:
            try:
                alt.append(x509.IPAddress(ipaddress.ip_address(address)))
            except ValueError:
                alt.append(x509.DNSName(address))
        cert = (
            x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)]))
            .issuer_name(ca_cert.subject)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now)
            .not_valid_after(now + datetime.timedelta(days=CERT_DAYS))
            .add_extension(x509.SubjectAlternativeName(alt), critical=False)
            .add_extension(
                x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                critical=False,
            )
            .sign(ca_key, hashes.SHA256())
        )
        save(name, key, cert)

    for host, addresses in routers.items():
        issue(router_identity(host), addresses)
    for name in identities():
        issue(name, [])
    return written


def router_identity(host: str) -> str:
    return f"router-{host}"


def tls_link(paths: CertPaths, *, listen: bool) -> dict[str, Any]:
    """Zenoh's transport/link/tls section for a session with this identity."""
    for path in (paths.ca, paths.cert, paths.key):
        if not path.exists():
            raise SecurityError(
                f"{path} is missing: make the site's certificates with `llmdrone deploy certs`, "
                "or put your own there (see docs/deployment.md, Certificates)"
            )
    link: dict[str, Any] = {
        "root_ca_certificate": str(paths.ca),
        "enable_mtls": True,
        "connect_private_key": str(paths.key),
        "connect_certificate": str(paths.cert),
        "verify_name_on_connect": True,
    }
    if listen:
        link["listen_private_key"] = str(paths.key)
        link["listen_certificate"] = str(paths.cert)
    return link


def access_control(site: str, routers: list[str]) -> dict[str, Any]:
    """The access-control section of every router of a site: Zenoh's ACL, by certificate name,
    derived from who publishes and who may ask on each key (schemas/keys.py)."""
    # A publisher that keeps samples answers history queries under its key's @adv chunk, which
    # "**" does not match: those keys are named on their own.
    history = f"llmdrone/{site}/**/@adv/**"
    rules: list[dict[str, Any]] = [
        _rule("deliver", _EVERYTHING, ["**", "**/@adv/**"], flow="egress"),
        _rule("routers", _EVERYTHING, ["**", "**/@adv/**"]),
        _rule("listen", _LISTEN, ["**", history]),
        _rule("history", ["query"], [history]),
    ]
    subjects: list[dict[str, Any]] = [
        {"id": "routers", "cert_common_names": [router_identity(r) for r in routers]}
    ]
    policies: list[dict[str, Any]] = [{"rules": ["deliver", "routers"], "subjects": ["routers"]}]
    for name in [*registry.NAMES, OPERATOR]:
        chunks = keys.name_chunks(name)
        own = [f"llmdrone/{site}/{chunk}/{rest}" for chunk in chunks for rest in ("**", "**/@adv/**")]
        own += [t.key(site) for t in keys.TOPICS if name in t.also_from]
        rules.append(
            _rule(f"{name}-own", ["put", "delete", "declare_queryable", "reply", "liveliness_token"], own)
        )
        granted = ["deliver", "listen", "history", f"{name}-own", *_asks(rules, name, site)]
        subjects.append({"id": name, "cert_common_names": [name]})
        policies.append({"rules": granted, "subjects": [name]})
    subjects.append({"id": VIEWER, "cert_common_names": [VIEWER]})
    viewer = ["deliver", "listen", "history", *_asks(rules, VIEWER, site)]
    policies.append({"rules": viewer, "subjects": [VIEWER]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def _asks(rules: list[dict[str, Any]], name: str, site: str) -> list[str]:
    """Add the rule that lets a role query the keys it may ask (Topic.askers), if any; return
    the names of the rules added."""
    asks = [key for t in keys.TOPICS if name in t.askers for key in _instances(t, site)]
    if not asks:
        return []
    rules.append(_rule(f"{name}-asks", ["query"], asks))
    return [f"{name}-asks"]


def _instances(topic: keys.Topic, site: str) -> list[str]:
    """A topic's key, and for an actor's own health, those of its instances too."""
    if topic in keys.HEALTH.values():
        return keys.every_instance(topic, site)
    return [topic.key(site)]


def _rule(name: str, messages: list[str], key_exprs: list[str], flow: str = "ingress") -> dict[str, Any]:
    return {"id": name, "messages": messages, "flows": [flow], "permission": "allow", "key_exprs": key_exprs}
