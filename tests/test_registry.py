"""The actor list exists once, in actors/registry.py, and everything else follows it."""

import argparse

import pytest

from llmdrone.actors import registry
from llmdrone.cli import build_parser
from llmdrone.schemas import keys
from tests.conftest import actor, free_endpoint, llmdrone_up


def test_every_registered_actor_has_the_actor_contract():
    for entry in registry.REGISTRY:
        module = registry.load(entry.name)
        assert callable(module.add_arguments) and callable(module.run), entry.name
        parser = argparse.ArgumentParser()
        module.add_arguments(parser)
        takes_grid = any("--grid" in a.option_strings for a in parser._actions)
        assert takes_grid == entry.takes_grid, f"{entry.name}: --grid and the registry disagree"


def test_keys_and_the_cli_follow_the_registry():
    assert set(keys.LOGS) == set(registry.NAMES)
    for name in registry.NAMES:
        assert build_parser().parse_args(["actor", name]).actor == name
    with pytest.raises(SystemExit):
        build_parser().parse_args(["actor", "telepathy"])
    assert set(registry.SIM_DEPLOYMENT) <= set(registry.NAMES)


@pytest.mark.integration
@pytest.mark.timeout(180)
def test_up_starts_every_registered_actor_and_each_declares_its_token(tmp_path, site):
    endpoint = free_endpoint()
    everyone = ",".join(registry.NAMES)
    args = ("--actors", everyone, "--grid", "4", "--record", str(tmp_path / "all.mcap"))
    with llmdrone_up(endpoint, site, tmp_path / "logs", *args) as up, actor("cli", endpoint, site) as cli:
        missing = cli.wait_for(registry.NAMES, 120)
        assert up.poll() is None, (tmp_path / "logs" / "up.log").read_text()
    assert missing == [], f"no liveliness token from {missing}"
