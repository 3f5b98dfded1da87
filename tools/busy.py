"""Run a command with every core kept busy, as a loaded machine would be: `python tools/busy.py
[--workers N] -- COMMAND...`. One spinning process per core (or N) runs beside the command and is
stopped when it ends; the command's exit status is this one's. `make test-stress` runs the
integration tests so, to find tests that pass only on an idle machine."""

from __future__ import annotations

import argparse
import multiprocessing
import os
import subprocess
import sys


def spin(parent: int) -> None:
    """Keep a core busy until this process's parent is gone, however it went."""
    count = 0
    while os.getppid() == parent:
        for _ in range(1_000_000):
            count = (count * 7 + 1) % 1_000_003


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--workers", type=int, default=os.cpu_count() or 1, help="spinning processes (default: one per core)"
    )
    parser.add_argument("command", nargs=argparse.REMAINDER, help="the command to run, after --")
    args = parser.parse_args()
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command:
        parser.error("give the command to run after --")
    me = os.getpid()
    spinners = [multiprocessing.Process(target=spin, args=(me,), daemon=True) for _ in range(args.workers)]
    for spinner in spinners:
        spinner.start()
    print(
        f"busy: {args.workers} spinning process(es) beside {' '.join(command)}", file=sys.stderr, flush=True
    )
    try:
        return subprocess.call(command)
    finally:
        for spinner in spinners:
            spinner.terminate()
        for spinner in spinners:
            spinner.join()


if __name__ == "__main__":
    sys.exit(main())
