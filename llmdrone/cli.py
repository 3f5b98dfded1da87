"""The `llmdrone` command."""

from __future__ import annotations

import argparse
import contextlib
import functools
import importlib
import os
import re
import sys
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, NoReturn, get_args

import msgspec

from llmdrone.actors import registry
from llmdrone.actors.drone.actor import add_link_arguments
from llmdrone.actors.planner.backends import BACKENDS
from llmdrone.actors.planner.config import PromptVariant, add_config_argument
from llmdrone.base.errors import LlmDroneError
from llmdrone.deployment import deployment_specs, fresh_sim_state
from llmdrone.schemas import keys
from llmdrone.schemas.actors import ActorNameError
from llmdrone.sim.crtp import DEFAULT_LINK, LINKS
from llmdrone.sim.models import DEFAULT_MODEL, MODELS

if TYPE_CHECKING:
    from llmdrone.actors.runtime import Actor
    from llmdrone.supervisor import Supervisor

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"
TOOL_GROUPS = {
    "camera": "set up a real camera",
    "vision": "make the block detector's data and train it",
}
TOOLS = {
    ("camera", "calibrate"): (
        "llmdrone.actors.camera.calibrate",
        "find a camera's intrinsics and distortion from views of a checkerboard or ChArUco board",
    ),
    ("vision", "dataset"): ("llmdrone.training.dataset", "render a labelled block dataset from the sim"),
    ("vision", "train"): (
        "llmdrone.training.train",
        "train the block detector (YOLOv8n, from its yaml) and export it as ONNX; needs the train extra",
    ),
}
"""Commands that are modules of their own: each has add_arguments(parser), main(args) -> exit code,
and a docstring that --help shows. Each imports what is heavy inside main."""
_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws)/(\[[0-9a-fA-F:]+\]|[\w.-]+):\d{1,5}$")


def endpoint(text: str) -> str:
    """An argparse type: a Zenoh endpoint, checked before any session sees it."""
    if not _ENDPOINT.match(text):
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a Zenoh endpoint: write PROTOCOL/HOST:PORT, for example tcp/10.0.0.5:7447"
        )
    return text


def _connection_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("bus")
    group.add_argument(
        "--config",
        type=Path,
        default=None,
        help="a Zenoh config file (default: deploy/client-local.json5, a client of this host's router)",
    )
    group.add_argument(
        "--connect",
        action="append",
        default=[],
        type=endpoint,
        metavar="ENDPOINT",
        help="Zenoh endpoint to connect to, e.g. tcp/10.0.0.5:7447 (repeatable)",
    )
    group.add_argument(
        "--listen",
        action="append",
        default=[],
        type=endpoint,
        metavar="ENDPOINT",
        help="Zenoh endpoint to listen on, e.g. tcp/0.0.0.0:7448 (repeatable)",
    )
    group.add_argument(
        "--site",
        default=keys.DEFAULT_SITE,
        help=f"site name in every key, llmdrone/<site>/... (default {keys.DEFAULT_SITE})",
    )
    group.add_argument("-v", "--verbose", action="store_true", help="log debug messages")


def _open_actor(
    name: str, args: argparse.Namespace, identity: str = "", wait_s: float | None = None
) -> Actor:
    """A session for a command or an actor: from a deployment file and this host's name, from a
    Zenoh config file, or from endpoints. A bad endpoint or file is a one-line error."""
    import json

    import zenoh

    from llmdrone import deployment
    from llmdrone.actors.runtime import Actor, setup_logging, zenoh_config

    setup_logging(args.verbose)
    site = args.site
    where = ", ".join(args.connect or args.listen) or str(args.config or "the local router")
    try:
        if getattr(args, "deployment", None):
            d = deployment.load(args.deployment)
            deployment.host_of(d, args.host or "")
            config = zenoh.Config.from_json5(
                json.dumps(deployment.session_config(d, args.host, identity or name))
            )
            site, where = d.site, d.endpoint(d.router_for(args.host))
        else:
            config = zenoh_config(args.config, connect=args.connect, listen=args.listen)
        if wait_s is not None:
            config.insert_json5("connect/timeout_ms", json.dumps(int(wait_s * 1000)))
        return Actor(name, config, site)
    except LlmDroneError as exc:
        usage_error(f"{name}: {exc}")
    except zenoh.ZError as exc:
        reason = str(exc).split("  at ")[0]  # Zenoh appends its source location
        waited = f" within {wait_s:g} s" if wait_s else ""
        usage_error(f"{name}: cannot reach {where}{waited}: {reason}. Is `llmdrone up` running there?")


def usage_error(message: str) -> NoReturn:
    """One line on stderr and exit status 2: what a bad endpoint, file, cell or option gets."""
    print(message, file=sys.stderr)
    raise SystemExit(2)


# --- subcommands -------------------------------------------------------------------------------


def cmd_actor(args: argparse.Namespace) -> int:
    # An open Zenoh session keeps the process alive, so it is closed however the actor ends.
    name = f"{args.actor}-{args.instance}" if getattr(args, "instance", None) else args.actor
    try:
        registry.check_name(name)
    except ActorNameError as exc:
        usage_error(f"actor: {exc}")
    # An instance shows its kind's certificate: its role is the kind's.
    with _open_actor(name, args, identity=args.actor) as actor:
        registry.load(args.actor).run(actor, args)
    return 0


def cmd_record(args: argparse.Namespace) -> int:
    args.actor = "recorder"
    return cmd_actor(args)


def cmd_view(args: argparse.Namespace) -> int:
    args.actor = "view"
    return cmd_actor(args)


def cmd_up(args: argparse.Namespace) -> int:
    import tempfile

    from llmdrone.supervisor import Supervisor

    if args.deployment:
        # the actors read their Zenoh configs from here for as long as they run
        with tempfile.TemporaryDirectory(prefix="llmdrone-zenoh-") as configs:
            return _supervise(_host_supervisor(args, Path(configs)))
    return _supervise(
        Supervisor(
            deployment_specs(args, args.record),
            listen=args.listen_router,
            site=args.site,
            max_restarts=args.max_restarts,
            log_dir=args.log_dir,
            verbose=args.verbose,
        )
    )


def _supervise(supervisor: Supervisor) -> int:
    fresh_sim_state(supervisor.specs, supervisor.site)
    supervisor.start()
    return supervisor.run_until_stopped()


def _host_supervisor(args: argparse.Namespace, config_dir: Path) -> Supervisor:
    """The part of a deployment file that runs on this host, its actors' Zenoh configs written
    in config_dir."""
    import json

    import zenoh

    from llmdrone import deployment
    from llmdrone.supervisor import Supervisor

    if not args.host:
        usage_error("up: --deployment needs --host, the name of this host in the file")
    try:
        d = deployment.load(args.deployment)
        deployment.host_of(d, args.host)
        router = d.router_for(args.host) == args.host
        router_config = json.dumps(deployment.router_config(d, args.host)) if router else None
        configs = deployment.write_configs(d, args.host, config_dir)
    except LlmDroneError as exc:
        usage_error(f"up: {exc}")
    return Supervisor(
        deployment.host_specs(d, args.host, configs, args.record),
        listen=d.endpoint(d.router_for(args.host)),
        site=d.site,
        router=zenoh.Config.from_json5(router_config) if router_config else None,
        secured=d.security == "tls",
        max_restarts=args.max_restarts,
        log_dir=args.log_dir,
        verbose=args.verbose,
    )


def cmd_deploy_certs(args: argparse.Namespace) -> int:
    from llmdrone import deployment, security

    try:
        d = deployment.load(args.deployment)
        routers = {h: [d.hosts[h].address] for h in d.router_hosts()}
        written = security.make_certs(args.out or d.cert_dir, routers, d.site)
    except LlmDroneError as exc:
        print(f"deploy certs: {exc}", file=sys.stderr)
        return 2
    folder = args.out or d.cert_dir
    print(
        f"wrote {len(written) // 2} certificates in {folder}. Copy ca.pem, and each host's router-<host> "
        "and actor certificates, to that host; keep ca.key off the hosts once you are done."
    )
    return 0


def cmd_build(args: argparse.Namespace) -> int:
    from llmdrone.client import BuildError, follow_args, summarise

    with _open_actor("cli", args, identity="operator", wait_s=args.wait) as actor:
        try:
            result = follow_args(actor, args, planner_wait_s=args.wait, best_effort=args.best_effort)
        except BuildError as exc:
            print(f"build: {exc}", file=sys.stderr)
            return 2
    print(summarise(result))
    return 0 if result.ok else 1


def cmd_status(args: argparse.Namespace) -> int:
    from llmdrone.status import main as status_main

    return status_main(args, _open_actor)


def cmd_drone_refill(args: argparse.Namespace) -> int:
    from llmdrone.actors.runtime import QueryError
    from llmdrone.client import refill_supply

    with _open_actor("cli", args, identity="operator", wait_s=args.wait) as actor:
        try:
            supply = refill_supply(actor)
        except QueryError as exc:
            print(f"drone refill: {exc}", file=sys.stderr)
            return 2
    print(f"the drone counts {supply.left} of {supply.slots} supply slots as full")
    return 0


def cmd_drone_stop(args: argparse.Namespace) -> int:
    from llmdrone.actors.runtime import QueryError
    from llmdrone.schemas.messages import EmergencyStop

    with _open_actor("cli", args, identity="operator", wait_s=args.wait) as actor:
        try:
            answer = actor.query(keys.DRONE_STOP, EmergencyStop(reason="llmdrone drone stop"), timeout_s=5)
        except QueryError as exc:
            print(f"drone stop: {exc}", file=sys.stderr)
            return 2
    print(("stopped: " if answer.stopped else "NOT stopped: ") + answer.detail)
    return 0 if answer.stopped else 1


def cmd_drone_check(args: argparse.Namespace) -> int:
    from llmdrone.actors.drone.actor import link_of, profile_of
    from llmdrone.actors.drone.check import check_vehicle
    from llmdrone.actors.drone.link import LinkError

    link = link_of(args, args.site)
    print(f"drone check: connecting to {args.uri}", flush=True)
    try:
        link.connect(preflight=False)
        report = check_vehicle(link, profile_of(args.profile))
    except LinkError as exc:
        print(f"drone check: {exc}", file=sys.stderr)
        return 2
    finally:
        link.close()
    width = max(len(name) for name, _ in report.fields)
    for name, value in report.fields:
        print(f"  {name:<{width}}  {value}")
    if report.problems:
        print("cannot fly a build:\n" + "\n".join(f"  - {p}" for p in report.problems))
        return 1
    print("ready to fly a build")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from llmdrone.demo import run_demo

    return run_demo(args)


def cmd_recover(args: argparse.Namespace) -> int:
    from llmdrone.recorder.recover import recover

    if args.output is not None:
        print(
            f"recover: -o {args.output} before recover is the recorder's; give it after: "
            f"llmdrone record recover {args.file} -o {args.output}",
            file=sys.stderr,
        )
        return 2
    target = args.recovered or args.file.with_suffix(".recovered.mcap")
    try:
        result = recover(args.file, target)
    except OSError as exc:
        print(f"recover: {exc}", file=sys.stderr)
        return 2
    lost = f"lost the last {result.lost_bytes} bytes ({result.error})" if result.error else "lost nothing"
    print(f"recovered {result.messages} messages into {target}; {lost}")
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from llmdrone.recorder.replay import run_replay

    return run_replay(args, functools.partial(_replacing_actors, args.listen_router, args.log_dir))


@contextlib.contextmanager
def _replacing_actors(
    listen: str, log_dir: Path | None, names: Sequence[str], grid: int, site: str
) -> Iterator[list[str]]:
    """The actors that replay runs live, under a supervisor with its router on listen, their
    journals apart from any earlier run of the same site; the endpoint that reaches them."""
    from llmdrone.deployment import ActorSpec
    from llmdrone.supervisor import Supervisor, local_endpoint

    specs = [ActorSpec(a, ["--grid", str(grid)] if registry.ACTORS[a].takes_grid else []) for a in names]
    with tempfile.TemporaryDirectory(prefix="llmdrone-replay-state-") as state:
        os.environ["LLMDRONE_STATE_DIR"] = state
        supervisor = Supervisor(specs, listen=listen, site=site, log_dir=log_dir)
        supervisor.start()
        try:
            yield [local_endpoint(listen)]
        finally:
            supervisor.stop()


def cmd_inspect(args: argparse.Namespace) -> int:
    from llmdrone.recorder.inspect import describe
    from llmdrone.recorder.mcapfile import RecordingError

    try:
        print(describe(args.file))
    except (OSError, RecordingError) as exc:
        print(f"inspect: {exc}", file=sys.stderr)
        return 2
    return 0


def cmd_eval_plans(args: argparse.Namespace) -> int:
    from llmdrone.actors.planner.backends import PlanningError
    from llmdrone.actors.planner.config import ConfigError, load_config
    from llmdrone.evaluate import SuiteError, default_out_dir, evaluate_variants, load_suite

    out = args.out or default_out_dir()
    try:
        config = load_config(args.planner_config)
        if args.no_repair:
            config = msgspec.structs.replace(config, repair=False)
        cases = load_suite(args.suite)
        variants = list(dict.fromkeys(args.prompt or [config.prompt]))
        summaries = evaluate_variants(cases, args.planner, config, variants, args.trials, out)
    except (ConfigError, SuiteError, PlanningError) as exc:
        print(f"eval: {exc}", file=sys.stderr)
        return 2
    for summary in summaries:
        print(
            f"prompt {summary['prompt']}: mean IoU {summary['mean_iou']:.3f} over {summary['cases']} cases "
            f"x {args.trials} trials, valid {summary['validity_rate']:.0%}"
        )
    print(f"wrote {out}/results.json and results.md" + (", and cases/" if len(summaries) == 1 else ""))
    return 0


def _prompt_variants(text: str) -> list[str]:
    """--prompt's value: one variant or several, comma-separated."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    known = get_args(PromptVariant)
    if unknown := [n for n in names if n not in known]:
        raise argparse.ArgumentTypeError(
            f"unknown prompt {', '.join(unknown)}; choose from {', '.join(known)}"
        )
    return names


def cmd_planner_check(args: argparse.Namespace) -> int:
    from llmdrone.actors.planner.check import check
    from llmdrone.actors.planner.config import ConfigError, load_config

    try:
        config = load_config(args.planner_config)
    except ConfigError as exc:
        print(f"planner check: {exc}", file=sys.stderr)
        return 2
    report = check(args.planner, config)
    print(report)
    return 0 if report.ok else 1


def cmd_report(args: argparse.Namespace) -> int:
    from llmdrone.report import write_report

    png = args.output or args.file.with_suffix(".png")
    try:
        write_report(args.file, png)
    except (OSError, LlmDroneError) as exc:
        print(f"report: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {png} and {png.with_suffix('.md')}")
    return 0


# --- options shared by several commands ---------------------------------------------------------

OBLIQUE = "90,65"
"""The sim's second camera, from the pad's +y side: staged on touching rows with a stack of two, it
settles what the view from above cannot tell and doubts a believed stack that is one block."""


def _oblique(text: str) -> str:
    if text != "off":
        from llmdrone.sim.actor import parse_direction

        parse_direction(text)
    return text


def _deployment_arguments(
    parser: argparse.ArgumentParser,
    *,
    grid: int,
    misplace: int,
    misplace_by: str | None,
    preset: str,
    profile: str,
    speed: float,
) -> None:
    """Options of the sim deployment that `up` and `demo` start."""
    parser.add_argument(
        "--actors",
        default=",".join(registry.SIM_DEPLOYMENT),
        help=f"comma-separated actors to run on this host (default {','.join(registry.SIM_DEPLOYMENT)})",
    )
    registry.add_grid_argument(parser, default=grid)
    parser.add_argument(
        "--misplace",
        type=int,
        default=misplace,
        metavar="N",
        help=f"the sim drops the Nth block in the wrong cell; 0 never (default {misplace})",
    )
    parser.add_argument(
        "--misplace-by",
        default=misplace_by,
        metavar="DX,DY",
        help=f"cells the sim misses by (default {misplace_by or '0,1'})",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the sim's errors")
    parser.add_argument(
        "--oblique",
        type=_oblique,
        default=OBLIQUE,
        metavar="AZIMUTH,ELEVATION|off",
        help="the sim's second camera, looking at the pad's centre from this direction in degrees "
        "(azimuth from the pad's x axis, elevation above it); vision asks it to settle what the view "
        f"from above cannot tell, a stack's top over its neighbours; off for none (default {OBLIQUE})",
    )
    parser.add_argument(
        "--preset",
        choices=["ideal", "lab", "windy"],
        default=preset,
        help=f"the sim's physical errors: estimate noise and bias, gusts (default {preset})",
    )
    parser.add_argument(
        "--profile",
        default=profile,
        help=f"the drone's flight profile: paper, fast, or a TOML file (default {profile})",
    )
    registry.add_magnet_argument(parser)
    parser.add_argument(
        "--vehicle",
        choices=sorted(MODELS),
        default=DEFAULT_MODEL,
        help="the simulated Crazyflie, with its firmware's defaults: cf21 (a 2.1, which arms itself) or "
        f"cf21bl (a 2.1 Brushless, armed before each take-off) (default {DEFAULT_MODEL})",
    )
    parser.add_argument(
        "--link",
        choices=sorted(LINKS),
        default=DEFAULT_LINK,
        help="how the simulated radio delays CRTP: ideal, radio (a Crazyradio's round trip and rate) "
        f"or lossy (one that resends a fifth of its tries) (default {DEFAULT_LINK})",
    )
    parser.add_argument(
        "--speed",
        type=float,
        default=speed,
        help=f"sim seconds per wall-clock second; the drone times its flight by the vehicle's clock, "
        f"so it keeps up (default {speed:g})",
    )
    parser.add_argument(
        "--crtp-port",
        type=int,
        default=19850,
        help="UDP port of the simulated Crazyflie, which the drone flies (default 19850)",
    )
    add_config_argument(parser)
    parser.add_argument(
        "--listen-router",
        default=DEFAULT_LISTEN,
        type=endpoint,
        metavar="ENDPOINT",
        help=f"where the local router listens; actors on other hosts connect here (default {DEFAULT_LISTEN})",
    )
    parser.add_argument(
        "--max-restarts",
        type=int,
        default=3,
        help="restarts allowed for an actor that keeps dying (default 3)",
    )
    parser.add_argument("--site", default=keys.DEFAULT_SITE, help="site name in every key")
    parser.add_argument("-v", "--verbose", action="store_true", help="actors log debug messages")


def _deployment_file_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("deployment file")
    group.add_argument(
        "--deployment",
        type=Path,
        default=None,
        metavar="TOML",
        help="a deployment file: hosts, their actors, routers, site and security (see deploy/)",
    )
    group.add_argument("--host", default="", help="this host's name in the deployment file")


def _build_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of a build, shared by `build` and `demo`."""
    parser.add_argument(
        "--planner",
        default="offline",
        choices=BACKENDS,
        help="offline needs no key; anthropic reads ANTHROPIC_API_KEY; openai and replay are set up "
        "in the planner actor's --planner-config (default offline)",
    )
    parser.add_argument(
        "--no-replan",
        action="store_true",
        help="place the first plan's cells whatever lands where, with no replan after a misplaced "
        "block, to compare the final pad with a build that replans",
    )
    parser.add_argument(
        "--timeout", type=float, default=1800.0, help="give up after this many seconds (default 1800)"
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="llmdrone",
        description="Aerial additive manufacturing: an LLM plans a block design, a drone builds "
        "it, and vision checks every placement. Every actor is its own process on Zenoh.",
        epilog="Start with `llmdrone demo`: a simulated build with the offline planner, no API key.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    up = sub.add_parser(
        "up",
        help="start every actor of a deployment on this host and supervise them",
        description="Start the actors of a deployment on this host, each as its own process, "
        "around a local Zenoh router. An actor that dies is reported and restarted a bounded "
        "number of times. Ctrl-C stops them all cleanly. With --deployment FILE --host NAME, the "
        "file gives this host's actors, its router's endpoints, the site, the pad and the "
        "security, and --actors, --grid, --listen-router and --site are not used.",
    )
    _deployment_arguments(up, grid=10, misplace=0, misplace_by=None, preset="lab", profile="paper", speed=1.0)
    up.add_argument(
        "--record",
        type=Path,
        default=None,
        metavar="MCAP",
        help="where the recorder writes (default: no recorder)",
    )
    _deployment_file_arguments(up)
    up.add_argument(
        "--log-dir",
        type=Path,
        default=None,
        help="write each actor's output to DIR/<actor>.log instead of the terminal",
    )
    up.set_defaults(func=cmd_up)

    actor = sub.add_parser(
        "actor",
        help="start one actor",
        description="Start one actor in this process. Point it at the rest of the system with "
        "a Zenoh config or --connect/--listen endpoints; this is how actors run on different "
        "machines.",
    )
    actors = actor.add_subparsers(dest="actor", required=True, metavar="NAME")
    for entry in registry.REGISTRY:
        one = actors.add_parser(entry.name, help=entry.help, description=entry.help.capitalize() + ".")
        registry.load(entry.name).add_arguments(one)
        if entry.instances:
            one.add_argument(
                "--instance",
                default=None,
                metavar="NAME",
                help=f"run as {entry.name}-NAME, one of several {entry.name} actors on the site: its "
                "liveliness token, health, log and traces are under that name (a-z, 0-9, _)",
            )
        _connection_arguments(one)
    actor.set_defaults(func=cmd_actor)

    build = sub.add_parser(
        "build",
        help="submit a design request to a running system and follow it",
        description="Submit a design request to the planner of a running system (see `up`), "
        "print its progress, and exit 0 if the build succeeds, 1 if it fails, 2 if it could "
        "not start.",
    )
    build.add_argument("request", help='the design, in words, e.g. "a 3 by 3 square in the top right"')
    build.add_argument(
        "--grid",
        type=int,
        default=0,
        metavar="N",
        help="cells per side of the build area, from the pad's bottom-left corner (default: the whole "
        "pad of the running system)",
    )
    _build_arguments(build)
    build.add_argument(
        "--best-effort",
        action="store_true",
        help="build what the offline planner read of a request it read only in part (a number, or a "
        "word naming a shape, a place or a size, it did not understand), instead of refusing it",
    )
    build.add_argument(
        "--wait", type=float, default=30.0, help="seconds to wait for a planner to appear (default 30)"
    )
    _connection_arguments(build)
    _deployment_file_arguments(build)
    build.set_defaults(func=cmd_build)

    from llmdrone import status as status_command

    status = sub.add_parser(
        "status",
        help="list the actors up on a site: host, version, uptime, restarts, last warning or error",
        description=status_command.__doc__,
    )
    status_command.add_arguments(status)
    _connection_arguments(status)
    _deployment_file_arguments(status)
    status.set_defaults(func=cmd_status)

    demo = sub.add_parser(
        "demo",
        help="up + build + report in one command",
        description="Start a simulated deployment, build a design with progress, then stop and "
        "write runs/<timestamp>/build.mcap and report.png. By default the sim misplaces one "
        "block so that a replan happens.",
    )
    demo.add_argument(
        "request", nargs="?", default="a smiley face", help="the design (default: a smiley face)"
    )
    _build_arguments(demo)
    demo.add_argument("--no-misplace", action="store_true", help="place every block where planned")
    demo.add_argument(
        "--runs", type=Path, default=Path("runs"), help="folder for run outputs (default runs/)"
    )
    _deployment_arguments(
        demo, grid=5, misplace=1, misplace_by="0,1", preset="ideal", profile="fast", speed=2.0
    )
    demo.set_defaults(func=cmd_demo)

    record = sub.add_parser(
        "record",
        help="run the recorder on its own, or recover a recording",
        description="Record every message of a site to MCAP until Ctrl-C: raw channels for "
        "replay plus Foxglove views (camera, logs, transforms, 3D scene). `llmdrone record "
        "recover FILE` rewrites a recording cut short, by SIGKILL or a full disk, into a valid file.",
    )
    registry.load("recorder").add_arguments(record)
    _connection_arguments(record)
    record.set_defaults(func=cmd_record)
    record_sub = record.add_subparsers(dest="record_command", metavar="{recover}")
    recover = record_sub.add_parser(
        "recover",
        help="rewrite a damaged recording into a valid one",
        description="Copy every complete record of a damaged MCAP file into a new, valid file, "
        "and say what was lost.",
    )
    recover.add_argument("file", type=Path, help="the damaged recording")
    recover.add_argument(
        "-o",
        "--output",
        dest="recovered",
        type=Path,
        default=None,
        help="where to write (default FILE with .recovered.mcap)",
    )
    recover.set_defaults(func=cmd_recover)

    live = registry.load("view")
    view = sub.add_parser(
        "view",
        help="watch a running build live in Foxglove",
        description="Serve a site's Foxglove views live, over the Foxglove WebSocket protocol, until "
        "Ctrl-C: the recording's views of the same messages (camera and vision's overlays, logs, "
        "transforms, the plan and the observed blocks in 3D, the drone's state, the build's progress). "
        f"Connect Foxglove to ws://127.0.0.1:{live.DEFAULT_PORT} and open deploy/foxglove-layout.json. "
        "It subscribes to the bus only for what a client shows. From another host: "
        + live.tunnel_hint(live.DEFAULT_PORT),
    )
    live.add_arguments(view)
    _connection_arguments(view)
    view.set_defaults(func=cmd_view)

    replay = sub.add_parser(
        "replay",
        help="publish a recording back on its keys",
        description="Republish a recording's messages on their keys with their recorded timing. "
        "--replace runs live actors in place of the recorded ones, and --compare reports where "
        "their outputs differ. In a terminal, space pauses, s steps and q quits.",
    )
    replay.add_argument("file", type=Path, help="an MCAP recording")
    replay.add_argument("--rate", type=float, default=1.0, help="speed factor (default 1)")
    replay.add_argument("--loop", action="store_true", help="start again at the end")
    replay.add_argument(
        "--start-offset", type=float, default=0.0, metavar="S", help="skip the first S seconds"
    )
    replay.add_argument("--duration", type=float, default=0.0, metavar="S", help="play only S seconds")
    registry.load("recorder").add_filter_arguments(replay)
    replay.add_argument(
        "--replace",
        nargs="+",
        default=[],
        metavar="ACTOR",
        choices=registry.NAMES,
        help="leave out these actors' messages and run them live instead (put FILE before this)",
    )
    replay.add_argument(
        "--compare",
        action="store_true",
        help="report where the replaced actors' new outputs differ from the recording",
    )
    replay.add_argument(
        "--connect",
        action="append",
        default=[],
        type=endpoint,
        metavar="ENDPOINT",
        help="join this router instead of hosting one",
    )
    replay.add_argument(
        "--listen-router",
        default=DEFAULT_LISTEN,
        type=endpoint,
        metavar="ENDPOINT",
        help=f"where the hosted router listens (default {DEFAULT_LISTEN})",
    )
    replay.add_argument("--site", default=None, help="publish under this site (default: the recorded one)")
    replay.add_argument("--log-dir", type=Path, default=None, help="write live actors' logs here")
    replay.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    replay.set_defaults(func=cmd_replay)

    inspect = sub.add_parser(
        "inspect",
        help="list a recording's channels, counts, rates and duration",
        description="List a recording's channels, schemas, message counts, rates and "
        "duration, like `mcap info`.",
    )
    inspect.add_argument("file", type=Path, help="an MCAP recording")
    inspect.set_defaults(func=cmd_inspect)

    evaluation = sub.add_parser("eval", help="evaluate parts of the system offline")
    what = evaluation.add_subparsers(dest="what", required=True, metavar="WHAT")
    plans = what.add_parser(
        "plans",
        help="score a planner on a suite of design requests",
        description="Plan every case of a JSONL suite with a planner, several trials each, and "
        "report IoU (new cells, and with existing blocks), validity and repairs, latency, tokens "
        "and cost. Writes results.json, results.md and a PNG a case.",
    )
    plans.add_argument("--suite", type=Path, required=True, help="JSONL file, one case per line")
    plans.add_argument(
        "--planner",
        default="offline",
        choices=BACKENDS,
        help="the backend to score (default offline)",
    )
    plans.add_argument("--trials", type=int, default=5, help="trials per case (default 5)")
    plans.add_argument(
        "--prompt",
        type=_prompt_variants,
        action="extend",
        metavar="VARIANT[,VARIANT]",
        help="the prompt's rules: default, or paper (every block on the pad is part of the design, and "
        "the model chooses the build order). Several, repeated or comma-separated, are each scored on "
        "the same cases, in a folder each, and compared (default: the config's prompt)",
    )
    plans.add_argument(
        "--no-repair",
        action="store_true",
        help="score the raw model: no reprompt after an invalid answer, and an answer that needs a "
        "repair (a design split over several objects, occupied cells) is invalid, IoU 0",
    )
    plans.add_argument(
        "--out", type=Path, default=None, help="output folder (default runs/eval-<timestamp>/)"
    )
    add_config_argument(plans, "--config")
    plans.set_defaults(func=cmd_eval_plans)

    deploy = sub.add_parser("deploy", help="set up a deployment across hosts")
    deploy_what = deploy.add_subparsers(dest="what", required=True, metavar="WHAT")
    certs = deploy_what.add_parser(
        "certs",
        help="make a site CA and the certificates of every router and role",
        description="Make a site CA, a certificate for each host's router (valid for its address) "
        "and one for each role (every actor, operator, viewer), for mutual TLS between hosts. "
        "Existing files are kept, so the command adds what a changed file needs. To use your own "
        "CA, put ca.pem and <name>.pem/<name>.key files with these common names in the folder.",
    )
    certs.add_argument("--deployment", type=Path, required=True, metavar="TOML", help="the deployment file")
    certs.add_argument("--out", type=Path, default=None, help="folder (default: the file's certs setting)")
    certs.set_defaults(func=cmd_deploy_certs)

    drone = sub.add_parser("drone", help="the drone: its supply, an emergency stop, a preflight check")
    drone_what = drone.add_subparsers(dest="what", required=True, metavar="WHAT")
    refill = drone_what.add_parser(
        "refill",
        help="the supply's pickup slots hold blocks again",
        description="After putting blocks back in the supply's pickup slots, tell the drone, so "
        "that it takes them from the first slot again. In the sim, the sim's slots are refilled too.",
    )
    refill.add_argument(
        "--wait", type=float, default=10.0, help="seconds to wait for the drone actor (default 10)"
    )
    _connection_arguments(refill)
    _deployment_file_arguments(refill)
    refill.set_defaults(func=cmd_drone_refill)
    stop = drone_what.add_parser(
        "stop",
        help="emergency stop: the vehicle's motors stop now, wherever it is",
        description="Ask the drone actor to stop the vehicle's motors at once, from any host with the "
        "operator's role. The vehicle drops where it is, and its supervisor locks it; the drone "
        "reboots it before its next take-off. The build in progress fails.",
    )
    stop.add_argument(
        "--wait", type=float, default=3.0, help="seconds to wait for the drone actor (default 3)"
    )
    _connection_arguments(stop)
    _deployment_file_arguments(stop)
    stop.set_defaults(func=cmd_drone_stop)
    check = drone_what.add_parser(
        "check",
        help="a preflight of the Crazyflie: what a build needs of it",
        description="Connect to a Crazyflie, real or simulated, and report its model, firmware, battery, "
        "decks, Lighthouse status and variance, its supervisor's state, its thrust base and mass, the "
        "params the drone needs and the link's quality. Exits 1, with the reasons, when the vehicle "
        "cannot fly a build, 2 when it cannot be reached. The drone actor must not be running: a "
        "Crazyflie takes one link at a time.",
    )
    add_link_arguments(check)
    check.add_argument("--site", default=keys.DEFAULT_SITE, help="site whose cflib cache to use")
    check.set_defaults(func=cmd_drone_check)

    planner = sub.add_parser("planner", help="check the LLM planner's set-up")
    planner_what = planner.add_subparsers(dest="what", required=True, metavar="WHAT")
    check = planner_what.add_parser(
        "check",
        help="send one small real request to the model, and report what works",
        description="Plan a one-block design twice with your key and planner config, and report "
        "the model that answered, whether its answer format and prompt caching work, the latency "
        "of each request and the cost (well under a cent). Run it first on a machine with a key.",
    )
    check.add_argument(
        "--planner",
        default="anthropic",
        choices=["anthropic", "openai"],
        help="the backend (default anthropic)",
    )
    add_config_argument(check, "--config")
    check.set_defaults(func=cmd_planner_check)

    for group, help_text in TOOL_GROUPS.items():
        group_parser = sub.add_parser(group, help=help_text)
        tools = group_parser.add_subparsers(dest="what", required=True, metavar="WHAT")
        for (of, name), (module_name, tool_help) in TOOLS.items():
            if of == group:
                module = importlib.import_module(module_name)
                tool = tools.add_parser(name, help=tool_help, description=module.__doc__)
                module.add_arguments(tool)
                tool.set_defaults(func=module.main)

    report = sub.add_parser(
        "report",
        help="draw a build's report from its MCAP file",
        description="Write a PNG of a recorded build: its plan, replans and final structure.",
    )
    report.add_argument("file", type=Path, help="an MCAP recording")
    report.add_argument("-o", "--output", type=Path, default=None, help="PNG to write (default FILE.png)")
    report.set_defaults(func=cmd_report)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)
