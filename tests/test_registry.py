"""The actor list exists once: the names in schemas/actors.py, each one's module, help and options
in actors/registry.py, and everything else (the CLI, `up`, the bus keys) follows them."""

import argparse
from pathlib import Path

import pytest

from llmdrone.actors import registry
from llmdrone.cli import build_parser, cmd_actor
from llmdrone.deployment import deployment_specs
from llmdrone.schemas import actors, keys
from tests.conftest import actor, free_endpoint, llmdrone_up

OTHER_ROLES = {"operator", "viewer"}
"""Who may ask queries without being an actor of the registry: the CLI's two roles."""


def test_every_registered_actor_has_the_actor_contract() -> None:
    for entry in registry.REGISTRY:
        module = registry.load(entry.name)
        assert module.__name__ == entry.module, f"{entry.name}: load() gave {module.__name__}"
        assert callable(module.add_arguments) and callable(module.run), entry.name
        parser = argparse.ArgumentParser()
        module.add_arguments(parser)
        takes_grid = any("--grid" in a.option_strings for a in parser._actions)
        assert takes_grid == entry.takes_grid, f"{entry.name}: --grid and the registry disagree"
        assert entry.help and entry.help == entry.help.strip(), f"{entry.name}: no help line"


def test_the_registry_holds_exactly_the_schemas_names_in_their_order() -> None:
    in_registry = tuple(entry.name for entry in registry.REGISTRY)
    assert in_registry == actors.NAMES, "a name missing, extra, repeated or out of order"
    assert registry.NAMES == actors.NAMES
    assert set(registry.ACTORS) == set(actors.NAMES)


def test_only_the_actors_that_may_run_more_than_once_have_instances() -> None:
    assert actors.MANY, "the camera, at least, may run more than once"
    assert set(actors.NAMES) >= actors.MANY, f"MANY names no actor: {actors.MANY - set(actors.NAMES)}"
    for entry in registry.REGISTRY:
        assert entry.instances == (entry.name in actors.MANY), entry.name
        if entry.instances:
            assert registry.check_name(f"{entry.name}-side") is entry
        else:
            assert registry.check_name(entry.name) is entry
            with pytest.raises(actors.ActorNameError, match="has no instances"):
                registry.check_name(f"{entry.name}-side")
    with pytest.raises(actors.ActorNameError, match="unknown actor 'telepathy'"):
        registry.check_name("telepathy")


def test_the_cli_starts_each_registered_actor_and_no_other(capsys: pytest.CaptureFixture[str]) -> None:
    parser = build_parser()
    for entry in registry.REGISTRY:
        args = parser.parse_args(["actor", entry.name])
        assert (args.actor, args.func) == (entry.name, cmd_actor)
        assert args.site == keys.DEFAULT_SITE and args.connect == [], "every actor takes the bus options"
        # --instance exactly for those that may run more than once
        if entry.instances:
            assert parser.parse_args(["actor", entry.name, "--instance", "side"]).instance == "side"
        else:
            assert not hasattr(args, "instance"), entry.name
            with pytest.raises(SystemExit) as refused:
                parser.parse_args(["actor", entry.name, "--instance", "side"])
            assert refused.value.code == 2
    capsys.readouterr()
    with pytest.raises(SystemExit) as refused:
        parser.parse_args(["actor", "telepathy"])
    assert refused.value.code == 2
    assert "invalid choice: 'telepathy'" in capsys.readouterr().err
    with pytest.raises(SystemExit) as shown:
        parser.parse_args(["actor", "--help"])
    assert shown.value.code == 0
    listed = capsys.readouterr().out
    for entry in registry.REGISTRY:
        assert entry.name in listed and entry.help[:30] in " ".join(listed.split()), entry.name


def test_what_up_starts_parses_under_each_actors_own_command_line(tmp_path: Path) -> None:
    """`up` turns its options into each actor's (--grid, the sim's port for the drone, the
    recorder's file); the supervisor runs `llmdrone actor NAME --connect .. --site .. ARGS`."""
    parser = build_parser()
    default = deployment_specs(parser.parse_args(["up"]), None)
    in_sim = [e.name for e in registry.REGISTRY if e.in_sim_deployment]
    assert "recorder" in in_sim
    assert [s.name for s in default] == [n for n in in_sim if n != "recorder"], "no recorder without --record"
    recording = parser.parse_args(["up", "--record", str(tmp_path / "r.mcap")])
    with_record = deployment_specs(recording, recording.record)
    assert [s.name for s in with_record] == in_sim
    recorder = next(s for s in with_record if s.name == "recorder")
    assert recorder.args[recorder.args.index("--output") + 1] == str(tmp_path / "r.mcap")
    assert set(registry.SIM_DEPLOYMENT) <= set(actors.NAMES)
    record = tmp_path / "all.mcap"
    everyone = parser.parse_args(["up", "--actors", ",".join(actors.NAMES), "--grid", "4"])
    specs = deployment_specs(everyone, record)
    assert [s.name for s in specs] == list(actors.NAMES)
    for spec in specs:
        argv = ["actor", spec.name, "--connect", "tcp/127.0.0.1:7447", "--site", "s", *spec.args]
        parsed = parser.parse_args(argv)
        assert parsed.actor == spec.name
        if registry.ACTORS[spec.name].takes_grid:
            assert parsed.grid == 4, spec
    with pytest.raises(SystemExit, match="unknown actor"):
        deployment_specs(parser.parse_args(["up", "--actors", "sim,telepathy"]), None)


def test_every_actor_has_its_log_trace_and_health_keys_and_they_read_back() -> None:
    for name in actors.NAMES:
        for topics, topic_name in ((keys.LOGS, "log"), (keys.TRACES, "trace"), (keys.HEALTH, "health")):
            key = f"llmdrone/s/{name}/{topic_name}"
            assert topics[name].key("s") == key
            assert keys.topic_of(key) is topics[name], key
    for name in actors.MANY:
        own = keys.own(keys.LOGS, f"{name}-side")
        assert own is not None and own.key("s") == f"llmdrone/s/{name}-side/log"
        assert keys.topic_of(own.key("s")) is keys.LOGS[name]
        assert keys.every_instance(keys.LOGS[name], "s") == [
            f"llmdrone/s/{name}/log",
            f"llmdrone/s/{name}-$*/log",
        ]
    assert keys.own(keys.LOGS, "telepathy") is None


def test_every_topic_is_published_and_asked_by_actors_of_the_registry() -> None:
    for topic in keys.TOPICS:
        assert topic.actor in actors.NAMES, topic
        assert set(topic.also_from) <= set(actors.NAMES), topic
        assert set(topic.askers) <= set(actors.NAMES) | OTHER_ROLES, topic
        assert (topic.kind == "query") == (topic.reply is not None), topic


@pytest.mark.integration
@pytest.mark.timeout(180)
def test_up_starts_every_registered_actor_and_each_declares_its_token(tmp_path: Path, site: str) -> None:
    endpoint = free_endpoint()
    everyone = ",".join(registry.NAMES)
    args = ("--actors", everyone, "--grid", "4", "--record", str(tmp_path / "all.mcap"))
    with llmdrone_up(endpoint, site, tmp_path / "logs", *args) as up, actor("cli", endpoint, site) as cli:
        missing = cli.wait_for(registry.NAMES, 120)
        assert up.poll() is None, (tmp_path / "logs" / "up.log").read_text()
    assert missing == [], f"no liveliness token from {missing}"
