"""Deployment files: what they say, and the clear errors for what they get wrong."""

from pathlib import Path

import pytest

from llmdrone import deployment, security
from llmdrone.actors import registry
from llmdrone.base.errors import LlmDroneError
from llmdrone.schemas import keys
from llmdrone.schemas import messages as m
from llmdrone.schemas.actors import instance_of, kind_of
from llmdrone.supervisor import security_note

DEPLOY = Path(__file__).parents[1] / "deploy"


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "site.toml"
    path.write_text(text)
    return path


def test_the_shipped_files_load():
    one = deployment.load(DEPLOY / "one-host.toml")
    assert one.security == "open" and one.endpoint("this") == "tcp/127.0.0.1:7447"
    three = deployment.load(DEPLOY / "three-hosts.toml")
    assert three.security == "tls" and three.router_hosts() == ["drone", "gpu", "laptop"]
    assert three.endpoint("gpu") == "tls/192.168.1.20:7447"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            '[hosts.a]\naddress = "10.0.0.1"\nactors = ["vision"]\n',
            'security = "open" is for one host on loopback',
        ),
        ('[hosts.a]\naddress = "127.0.0.1"\nactors = ["telepathy"]\n', "unknown actor 'telepathy'"),
        ('[hosts.a]\naddress = "127.0.0.1"\nactors = ["vision-2"]\n', "so vision has no instances"),
        ('[hosts.a]\naddress = "127.0.0.1"\nactors = ["camera-Top"]\n', "1 to 32 of a-z, 0-9 and _"),
        ('[hosts.a]\naddress = "127.0.0.1"\nactors = ["camera-"]\n', "1 to 32 of a-z, 0-9 and _"),
        (
            '[hosts.a]\naddress = "127.0.0.1"\nactors = ["camera-top"]\n'
            '[hosts.b]\naddress = "127.0.0.1"\nport = 7448\nactors = ["camera-top"]\n',
            "camera-top is listed on a and on b",
        ),
        (
            '[hosts.a]\naddress = "127.0.0.1"\nactors = ["camera-top"]\noptions = { camera-tip = [] }\n',
            "has options for camera-tip, which it does not run",
        ),
        ('routers = "site"\n[hosts.a]\naddress = "127.0.0.1"\n', 'routers = "site" needs router_host'),
        ('[hosts.a]\naddress = "127.0.0.1"\nport = 0\n', "has port 0"),
        ("hosts = 3\n", "is not valid: Expected `object`"),
        ("[hosts\n", "is not valid: Expected ']' at the end of a table"),
    ],
)
def test_a_bad_file_is_a_clear_error(tmp_path, text, message):
    with pytest.raises(deployment.DeploymentError) as caught:
        deployment.load(write(tmp_path, text))
    assert message in str(caught.value) and isinstance(caught.value, LlmDroneError)


def test_each_router_connects_to_the_hosts_before_it_and_checks_access(tmp_path):
    d = deployment.load(write(tmp_path, (DEPLOY / "three-hosts.toml").read_text()))
    security.make_certs(d.cert_dir, {h: [d.hosts[h].address] for h in d.router_hosts()}, d.site)
    laptop = deployment.router_config(d, "laptop")
    assert laptop["connect"]["endpoints"] == [d.endpoint("drone"), d.endpoint("gpu")]
    assert deployment.router_config(d, "drone")["connect"]["endpoints"] == []
    acl = laptop["access_control"]
    assert acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    assert rules["planner-asks"]["key_exprs"] == ["llmdrone/lab/coordsync/place", "llmdrone/lab/vision/scene"]
    health = [f"llmdrone/lab/{name}/health" for name in registry.NAMES]
    health.insert(health.index("llmdrone/lab/camera/health") + 1, "llmdrone/lab/camera-$*/health")
    assert rules["operator-asks"]["key_exprs"] == [
        "llmdrone/lab/planner/build",
        "llmdrone/lab/planner/status",
        "llmdrone/lab/drone/refill",
        "llmdrone/lab/drone/stop",
        "llmdrone/lab/sim/refill",
        *health,
    ]
    assert "llmdrone/lab/camera/frame" in rules["sim-own"]["key_exprs"], "the sim stands in for the camera"
    assert "llmdrone/lab/camera-$*/**" in rules["camera-own"]["key_exprs"], "cameras run as instances"
    assert not any("vision-" in k for k in rules["vision-own"]["key_exprs"]), "vision runs once a site"
    viewer = next(p for p in acl["policies"] if p["subjects"] == ["viewer"])
    assert viewer["rules"] == ["deliver", "listen", "history", "viewer-asks"]
    assert rules["viewer-asks"]["key_exprs"] == health, "a viewer commands nothing; it asks how actors are"
    session = deployment.session_config(d, "gpu", "vision")
    assert session["mode"] == "client" and session["transport"]["link"]["tls"]["enable_mtls"] is True


def test_missing_certificates_say_how_to_make_them(tmp_path):
    d = deployment.load(write(tmp_path, (DEPLOY / "three-hosts.toml").read_text()))
    with pytest.raises(security.SecurityError, match="llmdrone deploy certs"):
        deployment.session_config(d, "gpu", "vision")


def test_the_log_says_who_can_reach_the_router():
    assert "loopback only" in security_note("tcp/127.0.0.1:7447", secured=False)
    assert "OPEN TO THE NETWORK" in security_note("tcp/0.0.0.0:7447", secured=False)
    assert "mutual TLS" in security_note("tls/10.0.0.1:7447", secured=True)


def test_a_fresh_sim_starts_with_a_full_supply_and_a_pad_the_planner_remembers_empty(tmp_path, monkeypatch):
    from llmdrone.actors.drone.record import FlightRecord
    from llmdrone.actors.planner.journal import Journal

    monkeypatch.setenv("LLMDRONE_STATE_DIR", str(tmp_path))
    (tmp_path / "lab").mkdir()
    journal = Journal(tmp_path / "lab" / "planner.sqlite")
    journal.landed("b", 0, (1, 2))
    record = FlightRecord(tmp_path / "lab" / "drone.sqlite")
    record.use_slot()
    assert journal.pad() == {(1, 2)} and record.slots_used() == 1
    specs = [deployment.ActorSpec(name=name) for name in ("sim", "drone", "planner")]
    deployment.fresh_sim_state(specs[1:], "lab")
    assert journal.pad() == {(1, 2)} and record.slots_used() == 1, "no new sim, so the records stand"
    deployment.fresh_sim_state(specs, "lab")
    assert journal.pad() == set() and record.slots_used() == 0


def test_several_cameras_are_instances_of_the_camera_actor(tmp_path):
    """Each camera of a file runs as camera-NAME: its own process, token, health and log, with its
    kind's certificate; its frames are named NAME, and the live view shows every camera."""
    text = (
        'site = "lab"\n[hosts.a]\naddress = "127.0.0.1"\n'
        'actors = ["camera-top", "camera-side", "view"]\n'
        'options = { camera-side = ["--source", "1", "--name", "left"] }\n'
    )
    d = deployment.load(write(tmp_path, text))
    configs = deployment.write_configs(d, "a", tmp_path / "configs")
    specs = {s.name: s for s in deployment.host_specs(d, "a", configs, None)}
    assert specs["camera-top"].args[2:] == ["--instance", "top"]
    assert specs["camera-side"].args[2:] == ["--instance", "side", "--source", "1", "--name", "left"]
    view = specs["view"].args
    assert [view[i + 1] for i, a in enumerate(view) if a == "--camera"] == ["top", "left"]
    assert deployment.camera_names(d) == ["top", "left"]


def test_an_instances_own_keys_are_its_kinds_topics_under_its_name():
    log = keys.own(keys.LOGS, "camera-side")
    assert (
        log is not None and log.key("lab") == "llmdrone/lab/camera-side/log" and log.message is m.LogMessage
    )
    assert keys.own(keys.LOGS, "vision") is keys.LOGS["vision"]
    assert keys.own(keys.HEALTH, "cli") is None
    assert keys.topic_of("llmdrone/lab/camera-side/log") is keys.LOGS["camera"]
    assert keys.topic_of("llmdrone/lab/camera-side/health") is keys.HEALTH["camera"]
    assert keys.every_instance(keys.HEALTH["vision"], "lab") == ["llmdrone/lab/vision/health"]
    assert keys.camera_name("camera-side") == "side" and keys.camera_name("camera") == "camera"
    assert kind_of("camera-side") == "camera" and instance_of("camera") == ""


@pytest.mark.parametrize("magnet", ["passive", "switchable"])
def test_up_tells_the_sim_and_the_drone_the_same_magnet(magnet):
    from llmdrone.cli import build_parser

    specs = {
        s.name: s.args
        for s in deployment.deployment_specs(build_parser().parse_args(["up", "--magnet", magnet]), None)
    }
    for name in ("sim", "drone"):
        assert specs[name][specs[name].index("--magnet") + 1] == magnet, name
