"""Type-check the package as it installs. pyproject.toml maps llmdrone.actors to actors/ and so
on, which a type checker cannot follow through an editable install (an import hook). This stages
the sources as the installed package would lay them out, runs mypy there, and reports every
error at its path in this tree."""

from __future__ import annotations

import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STAGE = ROOT / ".typecheck"


def stage() -> dict[str, str]:
    """Copy each mapped package into STAGE; return staged path prefixes and their sources."""
    mapping = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    shutil.rmtree(STAGE, ignore_errors=True)
    origins = {}
    for package, source in sorted(mapping.items(), key=lambda item: item[0].count(".")):
        target = STAGE / package.replace(".", "/")
        target.mkdir(parents=True, exist_ok=True)
        for file in (ROOT / source).glob("*.py"):
            shutil.copy2(file, target / file.name)
        origins[f"{target.relative_to(STAGE)}/"] = f"{source}/"
    return origins


def main() -> int:
    origins = stage()
    targets = [str(STAGE / "llmdrone"), *(str(ROOT / d) for d in ("tests", "bench", "tools"))]
    result = subprocess.run(
        [sys.executable, "-m", "mypy", "--config-file", str(ROOT / "pyproject.toml"), *targets],
        cwd=STAGE,
        env={"MYPYPATH": str(STAGE), "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
    )
    # Longest staged prefix first, so llmdrone/actors/planner/ maps before llmdrone/actors/.
    prefixes = sorted(origins, key=len, reverse=True)
    for line in (result.stdout + result.stderr).splitlines():
        for prefix in prefixes:
            if line.startswith(prefix):
                line = origins[prefix] + line[len(prefix) :]
                break
        print(line.replace(str(ROOT) + "/", ""))
    return result.returncode


if __name__ == "__main__":
    sys.exit(main())
