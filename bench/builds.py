"""Whole builds of touching blocks under each physical preset, judged by the sim's ground truth.

Each build is a fresh system (`up`'s actors with their own router, site and state folder), one
design request through the offline planner, then the sim's truth read level by level once the
build has ended. A build:

- ended right: it reported ok, and the sim holds exactly the reported pad, cell by cell and level
  by level;
- failed with a clear reason: it reported not ok, and said why;
- reported done but wrong: it reported ok, and the sim holds something else. This must be 0.

The designs put blocks side by side, as real designs do: a full row, a hollow square, a plus and
an L. Blocks misplaced per build is what the build itself counted; time per block is in sim
seconds (wall seconds times --speed).

Run: `python bench/builds.py [--presets ideal,lab,windy] [--seeds 10] [--jobs 2] [--speed 2]`.
Every build's record goes to bench/out/builds.jsonl, and the table to stdout. A build that did
not end right keeps the truth's blocks (truth.json) beside its actors' logs, and one reported done
but wrong its recording too.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import shutil
import socket
import tempfile
import threading
import time
import uuid
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path

import msgspec

from llmdrone.actors.runtime import Actor, zenoh_config
from llmdrone.cli import build_parser
from llmdrone.client import BuildError, follow_build, refill_supply
from llmdrone.deployment import deployment_specs, fresh_sim_state
from llmdrone.schemas import keys
from llmdrone.schemas import messages as m
from llmdrone.supervisor import Supervisor, local_endpoint

DESIGNS = {
    "row": ("the bottom row", 6),
    "hollow square": ("a hollow square", 8),
    "plus": ("a plus", 7),
    "L": ("the letter L", 6),
}
"""Name: (request, grid). Every one of them puts blocks side by side."""
TRUTH_WAIT_S = 30.0
BUILD_TIMEOUT_S = 1500.0
OUT = Path(__file__).parent / "out" / "builds.jsonl"


@dataclass(frozen=True)
class Outcome:
    preset: str
    seed: int
    design: str
    verdict: str
    """"right", "failed" or "wrong"."""
    reported: list[tuple[int, int, int]]
    truth: list[tuple[int, int, int]]
    misplaced: int
    placed: int
    sim_s: float
    error: str
    final_check: str = ""


def free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def truth_after(cli: Actor, truths: list[m.SimTruth], since_ns: int) -> m.SimTruth | None:
    """The first truth the sim published after since_ns: the pad once the build has ended."""
    deadline = time.monotonic() + TRUTH_WAIT_S
    while time.monotonic() < deadline:
        later = [t for t in list(truths) if t.stamp_ns > since_ns]
        if later:
            return later[0]
        cli.sleep(0.1)
    return None


def _operator(cli: Actor, progress: m.BuildProgress) -> None:
    """What the person beside the pad does when the build waits on them: refill the supply.
    (The sim's own operator swaps flat batteries.)"""
    if progress.text.startswith("paused: the supply is empty"):
        threading.Thread(target=refill_supply, args=(cli,), name="bench-operator", daemon=True).start()


def one_build(preset: str, seed: int, design: str, profile: str, speed: float, logs: Path) -> Outcome:
    request, grid = DESIGNS[design]
    site = "bb" + uuid.uuid4().hex[:8]
    endpoint = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    state = tempfile.mkdtemp(prefix="llmdrone-bench-state-")
    os.environ["LLMDRONE_STATE_DIR"] = state
    up = ["up", "--grid", str(grid), "--preset", preset, "--seed", str(seed), "--profile", profile]
    up += ["--speed", str(speed), "--crtp-port", str(free_port(socket.SOCK_DGRAM))]
    folder = logs / f"{preset}-{seed}-{design}"
    up += ["--listen-router", endpoint, "--site", site, "--log-dir", str(folder)]
    up += ["--record", str(folder / "build.mcap")]
    args = build_parser().parse_args(up)
    specs = deployment_specs(args, args.record)
    supervisor = Supervisor(specs, listen=endpoint, site=site, log_dir=args.log_dir)
    fresh_sim_state(supervisor.specs, site)
    supervisor.start()
    truths: list[m.SimTruth] = []
    try:
        with Actor("cli", zenoh_config(connect=[local_endpoint(endpoint)]), site) as cli:
            cli.subscribe(keys.SIM_TRUTH, truths.append)
            cli.subscribe(keys.PLANNER_PROGRESS, lambda progress: _operator(cli, progress))
            missing = cli.wait_for([spec.name for spec in supervisor.specs], 120)
            try:
                if missing:
                    raise BuildError(f"{', '.join(missing)} did not start")
                result = follow_build(cli, request, grid, out=io.StringIO(), timeout_s=BUILD_TIMEOUT_S)
            except BuildError as exc:
                return Outcome(preset, seed, design, "failed", [], [], 0, 0, 0.0, f"did not run: {exc}")
            truth = truth_after(cli, truths, time.time_ns())
    finally:
        supervisor.stop()
        shutil.rmtree(state, ignore_errors=True)
    held = sorted((b.cell[0], b.cell[1], b.level) for b in (truth.blocks if truth else []) if b.cell)
    reported = sorted((*c.cell, level) for c in result.final_pad for level in range(c.height))
    verdict = "failed" if not result.ok else "right" if truth is not None and held == reported else "wrong"
    if verdict != "right" and truth is not None:
        # Where each block rests, to stage the scene again; a wrong build's recording has
        # vision's frames.
        (folder / "truth.json").write_bytes(msgspec.json.encode(truth))
    if verdict != "wrong":
        (folder / "build.mcap").unlink(missing_ok=True)
    error = result.error.splitlines()[0] if result.error else ""
    sim_s = result.elapsed_s * speed
    return Outcome(
        preset,
        seed,
        design,
        verdict,
        reported,
        held,
        result.misplaced,
        result.placed,
        sim_s,
        error,
        result.final_check,
    )


def table(outcomes: list[Outcome], presets: list[str]) -> Iterator[str]:
    yield (
        "| preset | builds | ended right | failed, clear reason | reported done but wrong "
        "| misplaced per build | sim s per block |"
    )
    yield "|---|---|---|---|---|---|---|"
    for preset in presets:
        mine = [o for o in outcomes if o.preset == preset]
        if not mine:
            continue
        n = len(mine)
        count = {v: sum(o.verdict == v for o in mine) for v in ("right", "failed", "wrong")}
        placed = sum(o.placed for o in mine)
        per_block = sum(o.sim_s for o in mine) / placed if placed else float("nan")
        yield (
            f"| {preset} | {n} | {count['right']} ({count['right'] / n:.0%}) | {count['failed']} | "
            f"{count['wrong']} | {sum(o.misplaced for o in mine) / n:.2f} | {per_block:.1f} |"
        )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--presets", default="ideal,lab,windy", help="comma-separated (default all three)")
    parser.add_argument("--seeds", type=int, default=10, help="seeds per preset and design (default 10)")
    parser.add_argument("--first-seed", type=int, default=1)
    parser.add_argument(
        "--designs", default=",".join(DESIGNS), help=f"comma-separated, of {', '.join(DESIGNS)}"
    )
    parser.add_argument("--profile", default="paper", help="the drone's flight profile (default paper)")
    parser.add_argument("--speed", type=float, default=2.0, help="sim seconds per wall second (default 2)")
    parser.add_argument("--jobs", type=int, default=2, help="builds at once (default 2)")
    args = parser.parse_args()
    presets = args.presets.split(",")
    runs = [
        (preset, seed, design)
        for seed in range(args.first_seed, args.first_seed + args.seeds)
        for preset in presets
        for design in args.designs.split(",")
    ]
    OUT.parent.mkdir(parents=True, exist_ok=True)
    logs = Path(tempfile.mkdtemp(prefix="llmdrone-bench-builds-"))
    print(f"builds: {len(runs)} builds, {args.jobs} at a time; actors' logs in {logs}", flush=True)
    outcomes: list[Outcome] = []
    with ProcessPoolExecutor(args.jobs) as pool, OUT.open("a") as record:
        futures = [pool.submit(one_build, *run, args.profile, args.speed, logs) for run in runs]
        for future in as_completed(futures):
            outcome = future.result()
            outcomes.append(outcome)
            record.write(json.dumps(asdict(outcome)) + "\n")
            record.flush()
            extra = f": {outcome.error}" if outcome.error else ""
            print(
                f"[{len(outcomes)}/{len(runs)}] {outcome.preset} seed {outcome.seed} {outcome.design}: "
                f"{outcome.verdict}, {outcome.placed} placed, {outcome.misplaced} misplaced{extra}",
                flush=True,
            )
    print("\n".join(table(outcomes, presets)))


if __name__ == "__main__":
    main()
