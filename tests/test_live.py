"""Against the real services, only when a key is set: `llmdrone planner check`, and a three-case
`eval plans`. CI has no key, so these skip there, saying why."""

import json
import os

import pytest

from tests.conftest import llmdrone

pytestmark = pytest.mark.live
SUITE = [
    {"id": "row", "grid": 5, "request": "fill the bottom row", "expected": [[x, 0] for x in range(5)]},
    {"id": "dot", "grid": 3, "request": "a single block in the centre", "expected": [[1, 1]]},
    {"id": "col", "grid": 4, "request": "fill the left column", "expected": [[0, y] for y in range(4)]},
]
KEYS = {"anthropic": "ANTHROPIC_API_KEY", "openai": "OPENAI_API_KEY"}


def needs_key(planner: str) -> None:
    if not os.environ.get(KEYS[planner]):
        pytest.skip(f"{KEYS[planner]} is not set: the live tests reach the real service only with a key")


@pytest.mark.parametrize("planner", sorted(KEYS))
def test_planner_check(planner):
    needs_key(planner)
    result = llmdrone("planner", "check", "--planner", planner)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "the plan is as expected" in result.stdout


@pytest.mark.parametrize("planner", sorted(KEYS))
def test_eval_three_cases(planner, tmp_path):
    needs_key(planner)
    suite = tmp_path / "suite.jsonl"
    suite.write_text("\n".join(json.dumps(case) for case in SUITE))
    out = tmp_path / "out"
    result = llmdrone(
        "eval", "plans", "--suite", str(suite), "--planner", planner, "--trials", "1", "--out", str(out)
    )
    assert result.returncode == 0, result.stderr
    report = json.loads((out / "results.json").read_text())
    assert report["validity_rate"] == 1.0 and report["mean_iou"] >= 0.6 and report["cost_usd"] > 0
