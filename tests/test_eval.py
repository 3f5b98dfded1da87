"""`llmdrone eval plans` on suites written here, with the offline planner and with the real
anthropic and openai SDKs against the local stand-in servers."""

import json
import statistics
from pathlib import Path

import pytest

from llmdrone.actors.planner.pricing import DEFAULT_PRICES, Usage
from llmdrone.actors.planner.prompt import system_prompt
from tests.conftest import llmdrone
from tests.llm_server import TEST_KEY, Fail, LlmServer, plan, text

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


BAR = {"title": "r", "new_cells": [[0, 0], [1, 0], [2, 0], [3, 0]], "existing_cells_used": [],
       "reasoning": "", "recoverable": True}  # fmt: skip
COL = {**BAR, "title": "c", "new_cells": [[1, 1], [1, 2], [1, 3]], "existing_cells_used": [[1, 0]]}
COL_ON_ITS_BLOCK = {**COL, "new_cells": [[1, 0], [1, 1], [1, 2], [1, 3]]}
"""Lists the case's existing block as new: the answer needs a repair."""
OFF_GRID = {**BAR, "new_cells": [[0, 0], [9, 0]]}


KEY_FROM_ENV = 'api_key_env = "OPENAI_API_KEY"\n'
"""The stand-in, like OpenAI, wants a key; the planner sends none to this machine unless told."""


def anthropic_env(server: LlmServer) -> dict[str, str]:
    return {"ANTHROPIC_API_KEY": TEST_KEY, "ANTHROPIC_BASE_URL": server.url}


def eval_plans(tmp_path, suite_lines, *args, env=None):
    tmp_path.mkdir(parents=True, exist_ok=True)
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
    # bar and col score 1 in both trials, odd 0: no case varies, but the trials pooled do.
    assert report["iou_variance_per_case_mean"] == 0 and per_case["bar"]["iou_variance"] == 0
    assert report["iou_variance_pooled"] == pytest.approx(statistics.pvariance([1, 1, 1, 1, 0, 0]))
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
    per_case = report["per_case"]
    for case in per_case:
        assert case["cost_usd"] == pytest.approx(Usage(**{k: case[k] for k in tokens}).cost_usd(price))
        assert case["input_tokens"] > 0 and case["cache_read_tokens"] + case["cache_write_tokens"] > 4096
    assert sum(c["cost_usd"] for c in per_case) == pytest.approx(report["cost_usd"])
    rows = {line.split(" | ")[0]: line for line in (out / "results.md").read_text().splitlines()}
    assert rows["| col"].endswith(f" | {per_case[1]['output_tokens']} | {per_case[1]['cost_usd']:.4f} |")


def test_no_repair_scores_the_raw_model_on_the_same_cases(tmp_path):
    """With repair, an answer off the grid is reprompted and occupied cells are dropped; with
    --no-repair, both answers are invalid and score 0, and nothing is asked twice."""
    lines = [json.dumps(c) for c in SUITE[:2]]
    with LlmServer([plan(OFF_GRID), plan(BAR), plan(COL_ON_ITS_BLOCK)]) as server:
        result, out = eval_plans(
            tmp_path / "a", lines, "--planner", "anthropic", "--trials", "1", env=anthropic_env(server)
        )
    assert result.returncode == 0, result.stderr
    repaired = json.loads((out / "results.json").read_text())
    assert repaired["mean_iou"] == 1.0 and repaired["repair"] is True
    assert repaired["reprompts"] == 1 and repaired["repairs"] == {"dropped_occupied": 1}

    with LlmServer([plan(OFF_GRID), plan(COL_ON_ITS_BLOCK)]) as server:
        args = ("--planner", "anthropic", "--trials", "1", "--no-repair")
        result, out = eval_plans(tmp_path / "b", lines, *args, env=anthropic_env(server))
    assert result.returncode == 0, result.stderr
    assert len(server.requests) == 2, "no reprompt"
    raw = json.loads((out / "results.json").read_text())
    assert raw["repair"] is False and raw["mean_iou"] == 0 and raw["validity_rate"] == 0
    assert raw["reprompts"] == 0 and raw["repairs"] == {}
    assert raw["failures"] == {"out_of_bounds": 1, "overlaps_existing": 1}
    assert all("with repair off" in c["errors"][0] for c in raw["per_case"])
    assert (out / "results.md").read_text().startswith("# Planner evaluation: anthropic, repair off")


def test_no_repair_counts_a_split_design_as_invalid(tmp_path):
    halves = [{**BAR, "new_cells": BAR["new_cells"][:2]}, {**BAR, "new_cells": BAR["new_cells"][2:]}]
    split = text(" ".join(json.dumps(h) for h in halves))
    config = tmp_path / "planner.toml"
    for flag, iou in (("", 1.0), ("--no-repair", 0.0)):
        with LlmServer([split]) as server:
            config.write_text(f'[openai]\nbase_url = "{server.url}"\noutput = "text"\n{KEY_FROM_ENV}')
            args = ("--planner", "openai", "--trials", "1", "--planner-config", str(config), *flag.split())
            result, out = eval_plans(
                tmp_path / (flag or "repaired"),
                [json.dumps(SUITE[0])],
                *args,
                env={"OPENAI_API_KEY": TEST_KEY},
            )
        assert result.returncode == 0, result.stderr
        report = json.loads((out / "results.json").read_text())
        assert report["mean_iou"] == iou, flag
    assert report["failures"] == {"schema_mismatch": 1}


def test_latency_is_per_call_with_retries_and_reprompts_counted_apart(tmp_path):
    script = [
        Fail(529, "overloaded_error", retry_after_s=0),
        plan(OFF_GRID, delay_s=0.3),
        plan(BAR, delay_s=0.3),
    ]
    with LlmServer(script) as server:
        args = ("--planner", "anthropic", "--trials", "1")
        result, out = eval_plans(tmp_path, [json.dumps(SUITE[0])], *args, env=anthropic_env(server))
    assert result.returncode == 0, result.stderr
    report = json.loads((out / "results.json").read_text())
    (case,) = report["per_case"]
    for where in (report, case):
        assert where["attempts"] == 3 and where["retries"] == 1 and where["reprompts"] == 1
    (trial,) = case["trials"]
    calls = trial["call_latencies_s"]
    assert len(calls) == 2 and all(0.3 <= c < 1.5 for c in calls), "the failed attempt is no call"
    assert 0.3 <= report["call_latency_p50_s"] < 1.5 and report["call_latency_p95_s"] == max(calls)
    assert report["plan_latency_p50_s"] == pytest.approx(sum(calls)) == trial["plan_latency_s"]
    assert "| bar | row 0 | 1.00 | 0.000 | 1.00 | 100% | " in (out / "results.md").read_text()


@pytest.mark.parametrize(("planner", "prompts"), [("anthropic", ["default,paper"]),
                                                  ("openai", ["default", "paper"])])  # fmt: skip
def test_prompt_variants_are_compared_on_the_same_cases(tmp_path, planner, prompts):
    """Each variant's system prompt goes out byte for byte the same on every call, is cached, and
    is that variant's; each gets its own results and a comparison sets them side by side."""
    lines = [json.dumps(c) for c in SUITE[:2]]
    with LlmServer([plan(BAR), plan(COL)] * 2) as server:
        config = tmp_path / "planner.toml"
        config.write_text(f'[openai]\nbase_url = "{server.url}"\n{KEY_FROM_ENV}')
        flags = [word for p in prompts for word in ("--prompt", p)]
        args = ("--planner", planner, "--trials", "1", "--planner-config", str(config), *flags)
        env = {**anthropic_env(server), "OPENAI_API_KEY": TEST_KEY}
        result, out = eval_plans(tmp_path, lines, *args, env=env)
    assert result.returncode == 0, result.stderr
    assert [r.status for r in server.requests] == [200] * 4
    if planner == "anthropic":
        assert all(r.body["system"][-1]["cache_control"] == {"type": "ephemeral"} for r in server.requests)
        systems = [r.body["system"][0]["text"] for r in server.requests]
        assert server.cache.writes == 2 and server.cache.reads == 2, "a cached prefix per variant"
    else:
        systems = [r.body["messages"][0]["content"] for r in server.requests]
    answer = "tool" if planner == "anthropic" else "json"
    assert systems == [system_prompt(answer, "default")] * 2 + [system_prompt(answer, "paper")] * 2
    assert "must become part of the design" in systems[2] and "bottom row first" in systems[0]
    for variant in ("default", "paper"):
        report = json.loads((out / variant / "results.json").read_text())
        assert report["prompt"] == variant and report["mean_iou"] == 1.0
        assert report["cache_read_tokens"] > 0, "the variant's second call read its cached prefix"
        assert (out / variant / "cases" / "col.png").exists()
    comparison = json.loads((out / "results.json").read_text())
    assert [v["prompt"] for v in comparison["variants"]] == ["default", "paper"]
    table = (out / "results.md").read_text()
    assert "| [default](default/results.md) | 1.000 |" in table and "| [paper](paper/results.md) |" in table


def test_an_unknown_prompt_variant_is_refused(tmp_path):
    result, _ = eval_plans(tmp_path, [json.dumps(SUITE[0])], "--prompt", "default,terse")
    assert result.returncode == 2 and "unknown prompt terse; choose from default, paper" in result.stderr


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
            tmp_path, lines, "--planner", planner, "--trials", "1", "--planner-config", str(config), env=env
        )
    assert result.returncode == 0, result.stderr
    assert [r.status for r in server.requests] == [200] * len(cases)
    report = json.loads((out / "results.json").read_text())
    assert report["mean_iou"] == 1.0 and report["validity_rate"] == 1.0
    assert report["cost_usd"] > 0 and report["cache_read_tokens"] > 0
