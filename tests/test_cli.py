"""The `llmdrone` command: every command's help and the parsing of a typical invocation, and, in
this process, every command that can run without a network, to its output and exit status.
What starts processes, routers or Zenoh sessions is marked integration."""

from __future__ import annotations

import argparse
import json
import re
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from llmdrone import cli
from llmdrone.actors.registry import NAMES
from llmdrone.cli import build_parser, main
from llmdrone.recorder.mcapfile import McapRecorder, read_messages
from llmdrone.schemas import keys
from llmdrone.schemas import messages as m
from tests.conftest import free_endpoint, llmdrone

COMMANDS = [
    "up",
    "actor",
    "build",
    "status",
    "demo",
    "record",
    "view",
    "replay",
    "inspect",
    "eval",
    "deploy",
    "drone",
    "planner",
    "camera",
    "vision",
    "report",
]
"""Every top-level command, in the order --help lists them."""
SUBCOMMANDS = [
    ["record", "recover"],
    ["eval", "plans"],
    ["deploy", "certs"],
    ["drone", "refill"],
    ["drone", "stop"],
    ["drone", "check"],
    ["planner", "check"],
    ["camera", "calibrate"],
    ["vision", "dataset"],
    ["vision", "train"],
    *(["actor", a] for a in NAMES),
]


def subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    """A parser's subcommands by name; none for a parser without any."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def help_of(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    with pytest.raises(SystemExit) as exit_:
        main([*argv, "--help"])
    assert exit_.value.code == 0
    return capsys.readouterr().out


def run(argv: list[str]) -> int:
    """main's exit status, whether it returns it or exits with it."""
    try:
        return main(argv)
    except SystemExit as exc:
        assert isinstance(exc.code, int), exc.code
        return exc.code


def test_every_command_and_subcommand_is_covered_here() -> None:
    top = subcommands(build_parser())
    assert list(top) == COMMANDS
    nested = [[name, sub] for name, parser in top.items() for sub in subcommands(parser)]
    assert sorted(nested) == sorted(SUBCOMMANDS)


def test_top_level_help_lists_every_command(capsys: pytest.CaptureFixture[str]) -> None:
    text = help_of([], capsys)
    for name in COMMANDS:
        assert f"    {name} " in text, name


@pytest.mark.parametrize("argv", [[c] for c in COMMANDS] + SUBCOMMANDS, ids=" ".join)
def test_every_command_explains_itself(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    text = help_of(argv, capsys)
    assert text.startswith("usage: llmdrone " + " ".join(argv))
    assert len(text.splitlines()) > 5
    parser = build_parser()
    for word in argv:
        parser = subcommands(parser)[word]
    for sub in subcommands(parser):
        assert re.search(rf"^    {sub}(\s|$)", text, re.M), f"{argv} does not list {sub}"


TOOL = "tool"
"""In PARSED: the command is a tool module's main (TOOLS in llmdrone/cli.py)."""
PARSED: list[tuple[list[str], dict[str, Any], Callable[..., int] | str]] = [
    (
        ["up", "--actors", "sim,planner", "--grid", "4", "--record", "b.mcap", "--preset", "ideal"],
        {"actors": "sim,planner", "grid": 4, "record": Path("b.mcap"), "preset": "ideal", "profile": "paper"},
        cli.cmd_up,
    ),
    (
        ["actor", "vision", "--grid", "6", "--site", "lab"],
        {"actor": "vision", "grid": 6, "site": "lab"},
        cli.cmd_actor,
    ),
    (
        ["build", "a heart", "--grid", "5", "--connect", "tcp/10.0.0.5:7447", "--site", "lab"],
        {
            "request": "a heart",
            "grid": 5,
            "connect": ["tcp/10.0.0.5:7447"],
            "planner": "offline",
            "wait": 30.0,
        },
        cli.cmd_build,
    ),
    (["status", "--json", "--timeout", "2"], {"json": True, "timeout": 2.0, "watch": False}, cli.cmd_status),
    (
        ["demo", "a bar", "--grid", "4", "--no-misplace"],
        {"request": "a bar", "grid": 4, "no_misplace": True, "misplace": 1, "profile": "fast", "speed": 2.0},
        cli.cmd_demo,
    ),
    (["demo"], {"request": "a smiley face", "grid": 5}, cli.cmd_demo),
    (["record", "-o", "b.mcap"], {"output": Path("b.mcap"), "record_command": None}, cli.cmd_record),
    (
        ["record", "recover", "b.mcap", "-o", "c.mcap"],
        {"file": Path("b.mcap"), "recovered": Path("c.mcap"), "record_command": "recover"},
        cli.cmd_recover,
    ),
    (["view", "--port", "8766"], {"port": 8766, "bind": "127.0.0.1"}, cli.cmd_view),
    (
        ["replay", "b.mcap", "--rate", "2", "--replace", "vision", "planner", "--compare"],
        {"file": Path("b.mcap"), "rate": 2.0, "replace": ["vision", "planner"], "compare": True},
        cli.cmd_replay,
    ),
    (["inspect", "b.mcap"], {"file": Path("b.mcap")}, cli.cmd_inspect),
    (
        ["eval", "plans", "--suite", "s.jsonl", "--trials", "1", "--prompt", "default,paper"],
        {"suite": Path("s.jsonl"), "trials": 1, "prompt": ["default", "paper"], "planner": "offline"},
        cli.cmd_eval_plans,
    ),
    (
        ["deploy", "certs", "--deployment", "d.toml", "--out", "c"],
        {"deployment": Path("d.toml"), "out": Path("c")},
        cli.cmd_deploy_certs,
    ),
    (["drone", "refill", "--wait", "1"], {"wait": 1.0}, cli.cmd_drone_refill),
    (["drone", "stop"], {"wait": 3.0}, cli.cmd_drone_stop),
    (
        ["drone", "check", "--uri", "udp://127.0.0.1:19850"],
        {"uri": "udp://127.0.0.1:19850", "profile": "paper"},
        cli.cmd_drone_check,
    ),
    (
        ["planner", "check", "--planner", "openai"],
        {"planner": "openai", "planner_config": None},
        cli.cmd_planner_check,
    ),
    (
        ["camera", "calibrate", "--images", "views", "--checkerboard", "9x6"],
        {"images": Path("views"), "checkerboard": (9, 6)},
        TOOL,
    ),
    (["vision", "dataset", "--out", "d", "--images", "2"], {"out": Path("d"), "images": 2}, TOOL),
    (["vision", "train", "--data", "d"], {"data": Path("d"), "imgsz": 320}, TOOL),
    (["report", "b.mcap", "-o", "r.png"], {"file": Path("b.mcap"), "output": Path("r.png")}, cli.cmd_report),
]


@pytest.mark.parametrize(("argv", "expected", "func"), PARSED, ids=[" ".join(a[:2]) for a, _, _ in PARSED])
def test_a_typical_invocation_parses_into_its_options(
    argv: list[str], expected: dict[str, Any], func: Callable[..., int] | str
) -> None:
    args = build_parser().parse_args(argv)
    assert args.command == argv[0]
    assert {k: getattr(args, k) for k in expected} == expected
    if func == TOOL:
        module_name, _ = cli.TOOLS[(argv[0], argv[1])]
        assert args.func.__module__ == module_name and args.func.__name__ == "main"
    else:
        assert args.func is func


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["build", "a heart", "--connect", "foo:bar"], "'foo:bar' is not a Zenoh endpoint"),
        (["eval", "plans", "--suite", "s.jsonl", "--prompt", "nonsense"], "unknown prompt nonsense"),
        (["replay", "b.mcap", "--replace", "telepathy"], "invalid choice: 'telepathy'"),
        (["drone", "fly"], "invalid choice: 'fly'"),
        (["eval", "plans"], "the following arguments are required: --suite"),
        (["deploy", "certs"], "the following arguments are required: --deployment"),
    ],
)
def test_a_bad_invocation_is_a_usage_error(
    argv: list[str], words: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert run(argv) == 2
    assert words in capsys.readouterr().err


# --- commands run here, with no network -----------------------------------------------------------


def deployment_file(folder: Path, port: int = 7447) -> Path:
    file = folder / "site.toml"
    file.write_text(
        f'site = "lab"\ngrid = 4\nsecurity = "tls"\n\n'
        f'[hosts.this]\naddress = "127.0.0.1"\nport = {port}\nactors = ["recorder", "vision"]\n'
    )
    return file


def test_deploy_certs_makes_a_ca_and_a_certificate_for_each_router_and_role(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from cryptography import x509

    out = tmp_path / "certs"
    assert main(["deploy", "certs", "--deployment", str(deployment_file(tmp_path)), "--out", str(out)]) == 0
    names = {"ca", "router-this", "operator", "viewer", *NAMES}
    assert {p.name for p in out.iterdir()} == {f"{n}.{ext}" for n in names for ext in ("pem", "key")}
    assert f"wrote {len(names)} certificates in {out}" in capsys.readouterr().out
    ca = x509.load_pem_x509_certificate((out / "ca.pem").read_bytes())
    router = x509.load_pem_x509_certificate((out / "router-this.pem").read_bytes())
    assert router.issuer == ca.subject
    ca_before = (out / "ca.pem").read_bytes()
    assert main(["deploy", "certs", "--deployment", str(deployment_file(tmp_path)), "--out", str(out)]) == 0
    assert (out / "ca.pem").read_bytes() == ca_before, "an existing CA is kept"
    capsys.readouterr()
    assert main(["deploy", "certs", "--deployment", str(tmp_path / "none.toml")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("deploy certs: cannot read") and str(tmp_path / "none.toml") in err


PROGRESS = m.BuildProgress(
    build_id="b1", stamp_ns=1, phase="placing", placed=0, planned=2, misplaced=0, replans=0, elapsed_s=0.0
)
PLAN = m.Plan(build_id="b1", revision=0, title="bar", grid=4, new=[(0, 1), (1, 1)], existing_used=[])
RESULT = m.BuildResult(
    build_id="b1",
    ok=True,
    request="a bar",
    grid=4,
    first_target=[(0, 1), (1, 1)],
    final_target=[(0, 1), (1, 1)],
    final_cells=[(0, 1), (1, 1)],
    placed=2,
    misplaced=0,
    replans=0,
    iou_first=1.0,
    iou_final=1.0,
    elapsed_s=3.0,
    final_check="vision's view of the whole pad agreed",
)


def recording(path: Path, progress: int = 3, chunk_size: int = 256 * 1024) -> Path:
    """A build's recording as the recorder writes it: a plan, progress a second apart, a result."""
    recorder = McapRecorder(path, chunk_size=chunk_size)
    start = time.time_ns()
    recorder.write(keys.PLANNER_PLAN.key("lab"), PLAN, start)
    for i in range(progress):
        recorder.write(keys.PLANNER_PROGRESS.key("lab"), PROGRESS, start + (i + 1) * 10**9)
    recorder.write(keys.PLANNER_RESULT.key("lab"), RESULT, start + (progress + 1) * 10**9)
    recorder.close()
    return path


def test_inspect_lists_a_recordings_channels_and_counts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = recording(tmp_path / "b.mcap")
    assert main(["inspect", str(path)]) == 0
    text = capsys.readouterr().out
    assert "library:     llmdrone" in text and "duration:    4.00 s" in text
    rows = {line.split()[-1]: line.split() for line in text.splitlines() if line.startswith(" ")}
    assert rows[keys.PLANNER_PROGRESS.key("lab")][0] == "3"
    assert rows[keys.PLANNER_PLAN.key("lab")][0] == "1"
    assert rows[keys.PLANNER_RESULT.key("lab")][0] == "1"
    not_mcap = tmp_path / "notes.mcap"
    not_mcap.write_text("just some text")
    assert main(["inspect", str(not_mcap)]) == 2
    assert "not a readable recording" in capsys.readouterr().err


def test_record_recover_rewrites_a_recording_cut_short(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    whole = recording(tmp_path / "b.mcap", progress=200, chunk_size=2_000)
    with whole.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    records = summary.statistics.message_count  # the Foxglove views' too
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(whole.read_bytes()[: whole.stat().st_size // 2])
    fixed = tmp_path / "fixed.mcap"
    assert main(["record", "recover", str(cut), "-o", str(fixed)]) == 0
    said = capsys.readouterr().out
    found = re.search(r"recovered (\d+) messages into (.+); lost the last \d+ bytes", said)
    assert found and found.group(2) == str(fixed), said
    assert 0 < int(found.group(1)) < records
    sent = [msg for _, msg, _ in read_messages(whole)]
    kept = [msg for _, msg, _ in read_messages(fixed)]
    assert 0 < len(kept) < len(sent) and kept == sent[: len(kept)], "what was written, up to the cut"
    assert main(["record", "recover", str(tmp_path / "none.mcap")]) == 2
    assert "recover:" in capsys.readouterr().err


def test_report_draws_a_recorded_build(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = recording(tmp_path / "b.mcap")
    png = tmp_path / "r.png"
    assert main(["report", str(path), "-o", str(png)]) == 0
    assert f"wrote {png} and {png.with_suffix('.md')}" in capsys.readouterr().out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (
        "final whole-pad check: vision's view of the whole pad agreed" in png.with_suffix(".md").read_text()
    )


def test_report_of_a_file_that_is_not_mcap(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not an mcap file")
    assert main(["report", str(bad)]) == 2
    assert "report:" in capsys.readouterr().err


def test_eval_plans_scores_a_one_case_suite_offline(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    suite = tmp_path / "suite.jsonl"
    case = {
        "id": "bar",
        "grid": 4,
        "request": "row 0",
        "existing": [],
        "expected": [[0, 0], [1, 0], [2, 0], [3, 0]],
    }
    suite.write_text(json.dumps(case) + "\n")
    out = tmp_path / "out"
    assert main(["eval", "plans", "--suite", str(suite), "--trials", "1", "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert "prompt default: mean IoU 1.000 over 1 cases x 1 trials, valid 100%" in said
    assert json.loads((out / "results.json").read_text())["mean_iou"] == 1.0
    assert (out / "cases" / "bar.png").is_file()
    assert main(["eval", "plans", "--suite", str(tmp_path / "none.jsonl"), "--out", str(out)]) == 2
    assert "eval:" in capsys.readouterr().err


def test_planner_check_without_a_key_says_what_it_needs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.delenv("ANTHROPIC_API_KEY", raising=False)
    assert main(["planner", "check", "--planner", "anthropic"]) == 1
    assert "cannot start the anthropic planner: the anthropic planner needs ANTHROPIC_API_KEY" in (
        capsys.readouterr().out
    )
    assert main(["planner", "check", "--planner-config", str(tmp_path / "none.toml")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("planner check: cannot read") and str(tmp_path / "none.toml") in err


def test_vision_dataset_renders_a_tiny_labelled_dataset(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "data"
    assert main(["vision", "dataset", "--out", str(out), "--images", "2", "--test", "0"]) == 0
    assert "wrote 2 images (1 train, 1 val, 0 test)" in capsys.readouterr().out
    assert (out / "data.yaml").is_file()
    for split in ("train", "val"):
        (image,) = (out / "images" / split).iterdir()
        (labels,) = (out / "labels" / split).iterdir()
        assert image.read_bytes()[:2] == b"\xff\xd8" and labels.stem == image.stem
        rows = [line.split() for line in labels.read_text().splitlines()]
        assert rows, "every image of the pad has blocks"
        for row in rows:
            assert row[0] == "0" and len(row) == 5 and all(0 <= float(v) <= 1 for v in row[1:]), row
    assert main(["vision", "dataset", "--out", str(out), "--images", "1"]) == 2
    assert "--images must be at least 2" in capsys.readouterr().err


def test_vision_train_and_camera_calibrate_without_their_inputs_say_so(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["vision", "train", "--data", str(tmp_path / "none")]) == 2
    assert "no dataset at" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["camera", "calibrate", "--images", str(tmp_path / "empty"), "--checkerboard", "9x6"]) == 2
    assert "holds no images" in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv", [["status"], ["build", "a heart"], ["drone", "refill"], ["drone", "stop"]], ids=" ".join
)
def test_a_command_of_a_running_site_with_an_unreadable_deployment_file_is_exit_2(
    argv: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = tmp_path / "none.toml"
    assert run([*argv, "--deployment", str(missing), "--host", "this"]) == 2
    err = capsys.readouterr().err
    assert re.search(rf"^\w+: cannot read .*{re.escape(str(missing))}", err), err
    assert "Traceback" not in err


def test_up_refuses_an_unknown_actor_and_a_deployment_without_its_host(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit, match=r"unknown actor\(s\) telepathy"):
        main(["up", "--actors", "sim,telepathy", "--listen-router", free_endpoint()])
    assert run(["up", "--deployment", str(deployment_file(tmp_path))]) == 2
    assert "up: --deployment needs --host" in capsys.readouterr().err
    assert run(["up", "--deployment", str(deployment_file(tmp_path)), "--host", "elsewhere"]) == 2
    assert "has no host 'elsewhere'; its hosts: this" in capsys.readouterr().err


def test_an_actor_instance_with_a_bad_name_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["actor", "camera", "--instance", "Side"]) == 2
    assert (
        "actor: 'camera-Side': an instance's name after camera- is 1 to 32 of a-z" in capsys.readouterr().err
    )


def test_replay_of_a_file_that_is_not_a_recording_or_holds_nothing_to_play(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    not_mcap = tmp_path / "notes.mcap"
    not_mcap.write_text("just some text")
    nowhere = ["--connect", free_endpoint()]
    assert main(["replay", str(not_mcap), *nowhere]) == 2
    assert "not a readable recording" in capsys.readouterr().err
    unknown = tmp_path / "unknown.mcap"
    with unknown.open("wb") as f:
        writer = Writer(f)
        writer.start()
        schema = writer.register_schema("acme.Widget", "jsonschema", b"{}")
        writer.add_message(writer.register_channel("acme/widgets", "json", schema), 1, b"{}", 1)
        writer.finish()
    assert main(["replay", str(unknown), *nowhere]) == 2
    assert "nothing to play" in capsys.readouterr().err


# --- in processes of their own ---------------------------------------------------------------------


@pytest.mark.integration
def test_build_without_a_running_system_fails_clearly() -> None:
    result = llmdrone(
        "build", "a heart", "--wait", "1", "--connect", free_endpoint(), "--site", "nobody", timeout=60
    )
    assert result.returncode == 2
    assert "cli: cannot reach tcp/127.0.0.1:" in result.stderr
    assert "Is `llmdrone up` running there?" in result.stderr
    assert "Traceback" not in result.stderr


@pytest.mark.integration
def test_unknown_actor_in_a_deployment_is_refused() -> None:
    result = llmdrone("up", "--actors", "sim,telepathy", "--listen-router", free_endpoint(), timeout=60)
    assert result.returncode != 0 and "unknown actor(s) telepathy" in result.stderr


@pytest.mark.integration
@pytest.mark.timeout(120)
def test_build_of_a_design_the_planner_cannot_plan_exits_1(tmp_path: Path) -> None:
    from tests.conftest import llmdrone_up

    endpoint, site = free_endpoint(), "cli" + tmp_path.name[-6:].replace("-", "")
    with llmdrone_up(endpoint, site, tmp_path, "--actors", "planner"):
        result = llmdrone(
            "build", "a purple dragon", "--grid", "5", "--connect", endpoint, "--site", site, timeout=90
        )
    assert result.returncode == 1, result.stdout + result.stderr
    assert "build FAILED: the offline planner does not understand" in result.stdout
    assert "final IoU: 0.000" in result.stdout, "no plan scores nothing"


@pytest.mark.integration
@pytest.mark.parametrize("bad", ["foo:bar", "tcp/", "10.0.0.5:7447"])
def test_a_bad_endpoint_is_one_line_and_exit_2(bad: str) -> None:
    result = llmdrone("build", "a heart", "--connect", bad, timeout=30)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert f"{bad!r} is not a Zenoh endpoint: write PROTOCOL/HOST:PORT" in result.stderr


def test_a_missing_zenoh_config_is_named_as_such(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "missing.json5"
    assert run(["record", "--config", str(missing)]) == 2
    assert f"cannot read the Zenoh config {missing}: no such file" in capsys.readouterr().err


def test_the_recorders_output_before_recover_is_refused_not_dropped(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert run(["record", "-o", str(tmp_path / "a.mcap"), "recover", str(tmp_path / "x.mcap")]) == 2
    assert "give it after" in capsys.readouterr().err
    assert not (tmp_path / "x.recovered.mcap").exists()
