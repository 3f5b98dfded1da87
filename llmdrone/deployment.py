"""The actors that `up` and `demo` start on this host, with the options each one needs."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

from llmdrone.actors import registry


@dataclass
class ActorSpec:
    """One actor to start: its name and its own options."""

    name: str
    args: list[str] = field(default_factory=list)


def deployment_specs(args: argparse.Namespace, record_to: Path | None) -> list[ActorSpec]:
    names = [n.strip() for n in args.actors.split(",") if n.strip()]
    unknown = sorted(set(names) - set(registry.NAMES))
    if unknown:
        raise SystemExit(f"up: unknown actor(s) {', '.join(unknown)}; known: {', '.join(registry.NAMES)}")
    specs = []
    for name in names:
        extra = ["--grid", str(args.grid)] if registry.ACTORS[name].takes_grid else []
        if name == "sim":
            extra += ["--seed", str(args.seed), "--misplace", str(args.misplace)]
            if args.misplace_by:
                extra += ["--misplace-by", args.misplace_by]
        if name == "planner" and args.planner_config:
            extra += ["--planner-config", str(args.planner_config)]
        if name == "recorder":
            if record_to is None:
                continue
            extra += ["--output", str(record_to), "--this-site-only"]
        specs.append(ActorSpec(name, extra))
    return specs


def run_dir(runs: Path) -> Path:
    return runs / datetime.now().strftime("%Y%m%d-%H%M%S")
