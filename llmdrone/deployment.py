"""A deployment is one file: the site, its hosts, the actors on each, the routers and security.
`up --deployment FILE --host NAME` starts one host's part; every endpoint comes from the file.

Each host that runs actors runs a Zenoh router (``routers = "per-host"``), which connects to the
routers of the hosts listed before it, or one router serves the whole site (``routers = "site"``,
on ``router_host``). Actors are clients of their host's router (or of the site's), so an actor
needs no listening port and joins from any machine that can reach a router.

With ``security = "tls"`` every link is mutually authenticated TLS, each session shows the
certificate of its role, and every router enforces the site's access control (llmdrone/security.py).
``security = "open"`` is for one host on loopback only.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any, Literal

import msgspec

from llmdrone import security
from llmdrone.actors import registry
from llmdrone.base.errors import LlmDroneError
from llmdrone.base.net import is_loopback
from llmdrone.base.toml import load_toml
from llmdrone.schemas import keys
from llmdrone.schemas.actors import ActorNameError, instance_of, kind_of


@dataclass
class ActorSpec:
    """One actor to start: its name and its own options."""

    name: str
    args: list[str] = field(default_factory=list)
    host: str = ""
    """The deployment file's name of the host it runs on; empty without a file."""


ROUTER_WAIT_MS = 30_000


class DeploymentError(LlmDroneError):
    pass


class Host(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    address: str
    """Where this host's router listens, as the other hosts reach it."""
    port: int = 7447
    actors: list[str] = msgspec.field(default_factory=list)
    options: dict[str, list[str]] = msgspec.field(default_factory=dict)
    """Extra options of an actor on this host: ``sim = ["--misplace", "2"]``."""


class Deployment(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    hosts: dict[str, Host]
    site: str = "local"
    grid: int = registry.DEFAULT_GRID
    security: Literal["open", "tls"] = "open"
    routers: Literal["per-host", "site"] = "per-host"
    router_host: str = ""
    """With routers = "site": the host whose router serves every actor."""
    certs: str = "certs"
    """The folder of the site CA and certificates, relative to this file."""
    source: str = ""
    """The file this was read from (set by load)."""

    @property
    def cert_dir(self) -> Path:
        return (Path(self.source).parent / self.certs).resolve()

    def router_hosts(self) -> list[str]:
        if self.routers == "site":
            return [self.router_host]
        return [name for name, host in self.hosts.items() if host.actors] or list(self.hosts)[:1]

    def endpoint(self, host: str) -> str:
        """The endpoint of a host's router."""
        h = self.hosts[host]
        proto = "tls" if self.security == "tls" else "tcp"
        address = f"[{h.address}]" if ":" in h.address else h.address
        return f"{proto}/{address}:{h.port}"

    def router_for(self, host: str) -> str:
        """The router that the sessions of a host connect to."""
        return self.router_host if self.routers == "site" else host


def load(path: Path) -> Deployment:
    deployment = load_toml(path, Deployment, "the deployment", DeploymentError)
    deployment = msgspec.structs.replace(deployment, source=str(path))
    _check(deployment, path)
    return deployment


def _check(d: Deployment, path: Path) -> None:
    if not d.hosts:
        raise DeploymentError(f"deployment {path} names no hosts")
    placed: dict[str, str] = {}
    for name, host in d.hosts.items():
        for actor in host.actors:
            try:
                registry.check_name(actor)
            except ActorNameError as exc:
                raise DeploymentError(f"deployment {path}: host {name}: {exc}") from None
            if actor in placed:
                raise DeploymentError(
                    f"deployment {path}: {actor} is listed on {placed[actor]} and on {name}; an actor runs "
                    f"once on a site (name several cameras camera-NAME, as camera-top and camera-side)"
                )
            placed[actor] = name
        stray = sorted(set(host.options) - set(host.actors))
        if stray:
            raise DeploymentError(
                f"deployment {path}: host {name} has options for {', '.join(stray)}, which it does not run; "
                f"its actors: {', '.join(host.actors) or 'none'}"
            )
        if not 0 < host.port < 65536:
            raise DeploymentError(f"deployment {path}: host {name} has port {host.port}, not 1 to 65535")
    if d.routers == "site" and d.router_host not in d.hosts:
        raise DeploymentError(f'deployment {path}: routers = "site" needs router_host, one of the hosts')
    if d.security == "open":
        remote = [n for n, h in d.hosts.items() if not is_loopback(h.address)]
        if remote:
            raise DeploymentError(
                f'deployment {path}: security = "open" is for one host on loopback, but '
                f'{", ".join(remote)} listen on other addresses. Use security = "tls" across hosts '
                "(and `llmdrone deploy certs` to make the certificates)"
            )


def host_of(d: Deployment, name: str) -> Host:
    if name not in d.hosts:
        raise DeploymentError(f"deployment {d.source} has no host {name!r}; its hosts: {', '.join(d.hosts)}")
    return d.hosts[name]


def router_config(d: Deployment, host: str) -> dict[str, Any]:
    """The Zenoh config of a host's router: listen on its address, connect to the routers of the
    hosts before it, and enforce the site's access control."""
    routers = d.router_hosts()
    earlier = routers[: routers.index(host)] if d.routers == "per-host" else []
    config: dict[str, Any] = {
        "mode": "router",
        "listen": {"endpoints": [d.endpoint(host)]},
        "connect": {"endpoints": [d.endpoint(h) for h in earlier]},
        "scouting": {"multicast": {"enabled": False}},
    }
    if d.security == "tls":
        paths = security.cert_paths(d.cert_dir, security.router_identity(host))
        config["transport"] = {"link": {"tls": security.tls_link(paths, listen=True)}}
        config["access_control"] = security.access_control(d.site, routers)
    return config


def session_config(d: Deployment, host: str, identity: str) -> dict[str, Any]:
    """The Zenoh config of one session on a host: an actor, or the operator's or a viewer's CLI."""
    config: dict[str, Any] = {
        "mode": "client",
        # Hosts come up in any order: a session waits for its router this long before failing.
        "connect": {"endpoints": [d.endpoint(d.router_for(host))], "timeout_ms": ROUTER_WAIT_MS},
        "scouting": {"multicast": {"enabled": False}},
    }
    if d.security == "tls":
        paths = security.cert_paths(d.cert_dir, identity)
        config["transport"] = {"link": {"tls": security.tls_link(paths, listen=False)}}
    return config


def write_configs(d: Deployment, host: str, folder: Path) -> dict[str, Path]:
    """Each actor's Zenoh config of a host, written where its process can read it."""
    folder.mkdir(parents=True, exist_ok=True)
    written = {}
    for name in host_of(d, host).actors:
        path = folder / f"{name}.json5"
        path.write_text(json.dumps(session_config(d, host, kind_of(name)), indent=1))
        written[name] = path
    return written


def host_specs(d: Deployment, host: str, configs: dict[str, Path], record_to: Path | None) -> list[ActorSpec]:
    """The actors of one host of a deployment file, each with its config and options."""
    h = host_of(d, host)
    specs = []
    for name in h.actors:
        kind = kind_of(name)
        extra = ["--grid", str(d.grid)] if registry.ACTORS[kind].takes_grid else []
        if kind != name:
            extra += ["--instance", instance_of(name)]
        if name == "recorder":
            # A deployment is one site, and its access control answers history queries for that
            # site alone: a recorder of every site would get nothing back after a restart.
            extra += ["--output", str(record_to or default_recording()), "--this-site-only"]
        if name == "view" and "--camera" not in h.options.get(name, []):
            extra += [arg for camera in camera_names(d) for arg in ("--camera", camera)]
        options = ["--config", str(configs[name]), *extra, *h.options.get(name, [])]
        specs.append(ActorSpec(name, options, host))
    return specs


def camera_names(d: Deployment) -> list[str]:
    """The frames' names of every camera of a deployment: the sim's two, and each camera actor's
    (its --name, or its instance's name), so that the live view shows them all."""
    names = []
    for host in d.hosts.values():
        for actor in host.actors:
            if actor == "sim":
                names += [keys.DEFAULT_CAMERAS[0], keys.SIM_OBLIQUE_CAMERA]
            elif kind_of(actor) == "camera":
                names.append(_option(host.options.get(actor, []), "--name") or keys.camera_name(actor))
    return names


def _option(options: list[str], flag: str) -> str:
    """The value of one option in an actor's option list (`--name X` or `--name=X`), or ""."""
    for i, arg in enumerate(options):
        if arg == flag and i + 1 < len(options):
            return options[i + 1]
        if arg.startswith(f"{flag}="):
            return arg.split("=", 1)[1]
    return ""


def deployment_specs(args: argparse.Namespace, record_to: Path | None) -> list[ActorSpec]:
    """The actors of the one-host sim deployment that `up` and `demo` start without a file."""
    names = [n.strip() for n in args.actors.split(",") if n.strip()]
    unknown = sorted(set(names) - set(registry.NAMES))
    if unknown:
        raise SystemExit(f"up: unknown actor(s) {', '.join(unknown)}; known: {', '.join(registry.NAMES)}")
    specs = []
    for name in names:
        extra = ["--grid", str(args.grid)] if registry.ACTORS[name].takes_grid else []
        if registry.ACTORS[name].takes_grid and args.pad:
            extra += ["--pad", str(args.pad)]
        if name == "sim":
            extra += ["--seed", str(args.seed), "--misplace", str(args.misplace), "--preset", args.preset]
            extra += ["--crtp-port", str(args.crtp_port), "--speed", str(args.speed)]
            extra += ["--vehicle", args.vehicle, "--link", args.link, "--magnet", args.magnet]
            if args.misplace_by:
                extra += ["--misplace-by", args.misplace_by]
            if args.oblique != "off":
                extra += ["--oblique", args.oblique]
        if name == "drone":
            extra += ["--uri", f"udp://127.0.0.1:{args.crtp_port}", "--profile", args.profile]
            extra += ["--magnet", args.magnet]
        if name == "planner" and args.planner_config:
            extra += ["--planner-config", str(args.planner_config)]
        if name == "recorder":
            if record_to is None:
                continue
            extra += ["--output", str(record_to), "--this-site-only"]
        specs.append(ActorSpec(name, extra))
    return specs


def fresh_sim_state(specs: list[ActorSpec], site: str) -> None:
    """A sim starts with every supply slot full and an empty pad, so when this host starts one
    beside the drone, the drone's record of emptied slots starts again too, and beside the
    planner, the planner's memory of the pad. Restarts of any of them keep their records."""
    from llmdrone.actors.drone.record import FlightRecord
    from llmdrone.actors.planner.journal import Journal
    from llmdrone.actors.runtime import state_dir

    names = {spec.name for spec in specs}
    if "sim" not in names:
        return
    state_dir(site).mkdir(parents=True, exist_ok=True)
    if "drone" in names:
        FlightRecord(state_dir(site) / "drone.sqlite").refill()
    if "planner" in names:
        Journal(state_dir(site) / "planner.sqlite").clear_pad()


def default_recording() -> Path:
    return run_dir(Path("runs")) / "build.mcap"


def run_dir(runs: Path) -> Path:
    return runs / datetime.now().strftime("%Y%m%d-%H%M%S")
