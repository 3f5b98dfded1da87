"""`llmdrone demo`: start a simulated deployment, run one build, stop, and write the report."""

from __future__ import annotations

import argparse
import os
import sys

from llmdrone.actors.runtime import Actor, setup_logging, zenoh_config
from llmdrone.base.errors import LlmDroneError
from llmdrone.client import BuildError, follow_args, summarise
from llmdrone.deployment import deployment_specs, fresh_sim_state, run_dir
from llmdrone.report import write_report
from llmdrone.supervisor import Supervisor, local_endpoint


def run_demo(args: argparse.Namespace) -> int:
    setup_logging(args.verbose)
    if args.no_misplace:
        args.misplace = 0
    out = run_dir(args.runs)
    mcap_path, png = out / "build.mcap", out / "report.png"
    # A demo is a fresh simulated world: its actors keep their journals and records with the run,
    # not with the site's, or the next demo would start from a pad and a supply it never had.
    os.environ["LLMDRONE_STATE_DIR"] = str((out / "state").resolve())
    supervisor = Supervisor(
        deployment_specs(args, mcap_path),
        listen=args.listen_router,
        site=args.site,
        max_restarts=args.max_restarts,
        log_dir=out / "logs",
        verbose=args.verbose,
    )
    print(f"demo: starting {len(supervisor.specs)} actors; their logs go to {out / 'logs'}")
    fresh_sim_state(supervisor.specs, args.site)
    supervisor.start()
    code = 0
    try:
        config = zenoh_config(connect=[local_endpoint(args.listen_router)])
        with Actor("cli", config, args.site) as cli:
            result = follow_args(cli, args)
    except BuildError as exc:
        print(f"demo: {exc}", file=sys.stderr)
        result, code = None, 2
    except KeyboardInterrupt:
        print("demo: interrupted", file=sys.stderr)
        result, code = None, 130
    finally:
        supervisor.stop()
    if result is not None:
        print(summarise(result))
        code = 0 if result.ok else 1
    try:
        write_report(mcap_path, png)
        print(f"wrote {mcap_path}, {png} and {png.with_suffix('.md')}")
    except (OSError, LlmDroneError) as exc:
        print(f"demo: no report: {exc}", file=sys.stderr)
    return code
