"""`llmdrone eval plans` on suites written here, with the offline planner and with the real
anthropic SDK against the local stand-in server."""

import json
from pathlib import Path

import pytest

from llmdrone.actors.planner.pricing import DEFAULT_PRICES, Usage
from tests.conftest import llmdrone
from tests.llm_server import TEST_KEY, LlmServer, plan

pytestmark = pytest.mark.integration

SUITE = [
    {
        "id": "bar",
        "grid": 4,
        "request": "row 0",
        "existing": [],
        "expected": [[0, 0], [1, 0], [2, 0], [3, 0]],
    },
    {
        "id": "col",
        "grid": 4,
        "request": "column 1",
        "existing": [[1, 0]],
        "expected": [[1, 0], [1, 1], [1, 2], [1, 3]],
    },
    {"id": "odd", "grid": 4, "request": "a purple dragon", "existing": [], "expected": [[0, 0]]},
]


def eval_plans(tmp_path, suite_lines, *args, env=None):
    suite = tmp_path / "suite.jsonl"
    suite.write_text("\n".join(suite_lines) + "\n")
    out = tmp_path / "out"
    result = llmdrone("eval", "plans", "--suite", str(suite), "--out", str(out), *args, env=env)
    return result, out


def test_offline_eval_writes_json_markdown_and_pictures(tmp_path):
    result, out = eval_plans(tmp_path, [json.dumps(c) for c in SUITE], "--trials", "2")
    assert result.returncode == 0, result.stderr
    report = json.loads((out / "results.json").read_text())
    assert report["mean_iou"] == pytest.approx(2 / 3)
    assert report["validity_rate"] == pytest.approx(2 / 3)
    per_case = {c["id"]: c for c in report["per_case"]}
    assert per_case["col"]["mean_iou"] == 1.0 and per_case["col"]["mean_iou_with_existing"] == 1.0
    assert per_case["odd"]["validity_rate"] == 0 and "does not understand" in per_case["odd"]["errors"][0]
    assert len(per_case["bar"]["trials"]) == 2
    assert "| bar | row 0 | 1.00 |" in (out / "results.md").read_text()
    assert sorted(p.name for p in (out / "cases").iterdir()) == ["bar.png", "col.png", "odd.png"]
    assert "[3/3] odd: IoU 0.00" in result.stderr


def test_anthropic_eval_counts_tokens_and_cost(tmp_path):
    answers = [
        plan(
            {
                "title": "r",
                "new_cells": [[0, 0], [1, 0], [2, 0], [3, 0]],
                "existing_cells_used": [],
                "reasoning": "",
                "recoverable": True,
            }
        ),
        plan(
            {
                "title": "c",
                "new_cells": [[1, 0], [1, 1], [1, 2]],
                "existing_cells_used": [[1, 0]],
                "reasoning": "",
                "recoverable": True,
            }
        ),
    ]
    with LlmServer(answers) as server:
        env = {"ANTHROPIC_API_KEY": TEST_KEY, "ANTHROPIC_BASE_URL": server.url}
        result, out = eval_plans(
            tmp_path, [json.dumps(c) for c in SUITE[:2]], "--planner", "anthropic", "--trials", "1", env=env
        )
    assert result.returncode == 0, result.stderr
    report = json.loads((out / "results.json").read_text())
    assert report["attempts"] == 2
    assert report["cache_write_tokens"] > 4096 and report["cache_read_tokens"] == report["cache_write_tokens"]
    price = DEFAULT_PRICES["claude-sonnet-5"]
    tokens = {
        k: report[k] for k in ("input_tokens", "output_tokens", "cache_read_tokens", "cache_write_tokens")
    }
    assert report["cost_usd"] == pytest.approx(Usage(**tokens).cost_usd(price))
    assert 0 < report["input_tokens"] < report["cache_read_tokens"]
    assert report["repairs"] == {"dropped_occupied": 1}
    assert report["mean_iou"] == pytest.approx((1 + 2 / 3) / 2)


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("{not json", "suite.jsonl:1: not a valid case"),
        ('{"id": "x", "grid": 3, "request": "r", "expected": [[5, 5]]}', "cells off its grid"),
    ],
)
def test_a_bad_suite_is_a_clear_error(tmp_path, line, message):
    result, _ = eval_plans(tmp_path, [line])
    assert result.returncode == 2 and message in result.stderr


@pytest.mark.parametrize("planner", ["anthropic", "openai"])
def test_the_shipped_suite_runs_against_the_strict_stand_in(tmp_path, planner):
    """Every request of bench/suites/plans.jsonl, with its scene, is one the real API accepts; a
    model that answers each with the expected design scores 1.0."""
    lines = (Path(__file__).parents[1] / "bench" / "suites" / "plans.jsonl").read_text().splitlines()
    cases = [json.loads(line) for line in lines if line.strip()]
    answers = []
    for case in cases:
        existing = [tuple(c) for c in case.get("existing", [])]
        new = [c for c in case["expected"] if tuple(c) not in existing]
        used = [c for c in case["expected"] if tuple(c) in existing]
        answers.append(plan({"title": case["id"], "new_cells": new, "existing_cells_used": used,
                             "reasoning": "", "recoverable": True}))  # fmt: skip
    with LlmServer(answers) as server:
        config = tmp_path / "planner.toml"
        config.write_text(f'[openai]\nbase_url = "{server.url}"\napi_key_env = "OPENAI_API_KEY"\n')
        env = {"ANTHROPIC_API_KEY": TEST_KEY, "OPENAI_API_KEY": TEST_KEY, "ANTHROPIC_BASE_URL": server.url}
        result, out = eval_plans(
            tmp_path, lines, "--planner", planner, "--trials", "1", "--config", str(config), env=env
        )
    assert result.returncode == 0, result.stderr
    assert [r.status for r in server.requests] == [200] * len(cases)
    report = json.loads((out / "results.json").read_text())
    assert report["mean_iou"] == 1.0 and report["validity_rate"] == 1.0
    assert report["cost_usd"] > 0 and report["cache_read_tokens"] > 0
