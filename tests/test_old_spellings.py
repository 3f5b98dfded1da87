"""Flags renamed so that one name means one thing keep their old spelling for one release: it
still works, and says on stderr which flag to give instead."""

from __future__ import annotations

from pathlib import Path

import pytest

from llmdrone.cli import build_parser


@pytest.mark.parametrize(
    ("argv", "dest", "value", "new"),
    [
        (
            ["eval", "plans", "--suite", "s.jsonl", "--config", "p.toml"],
            "planner_config",
            Path("p.toml"),
            "--planner-config",
        ),
        (["planner", "check", "--config", "p.toml"], "planner_config", Path("p.toml"), "--planner-config"),
        (["actor", "view", "--host", "0.0.0.0"], "bind", "0.0.0.0", "--bind"),
        (["view", "--host", "0.0.0.0"], "bind", "0.0.0.0", "--bind"),
    ],
)
def test_an_old_spelling_works_and_names_the_new_one(capsys, argv, dest, value, new):
    args = build_parser().parse_args(argv)
    assert getattr(args, dest) == value
    assert f"give {new} instead" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "dest", "value"),
    [
        (
            ["eval", "plans", "--suite", "s.jsonl", "--planner-config", "p.toml"],
            "planner_config",
            Path("p.toml"),
        ),
        (["view", "--bind", "0.0.0.0"], "bind", "0.0.0.0"),
        (["actor", "planner", "--config", "zenoh.json5"], "config", Path("zenoh.json5")),
    ],
)
def test_the_new_spelling_is_quiet_and_config_on_an_actor_is_the_zenoh_config(capsys, argv, dest, value):
    args = build_parser().parse_args(argv)
    assert str(getattr(args, dest)) == str(value)
    assert capsys.readouterr().err == ""
