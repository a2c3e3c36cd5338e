"""The secure profile without processes: the key folder (certificates, modes, chain),
the node configurations, the access control generated from the run configuration (read
with Zenoh's own key-expression inclusion), and the launcher's options."""

from __future__ import annotations

import json
import stat

import pytest
import zenoh
from certificates import cert, forge
from cryptography import x509
from cryptography.x509.oid import NameOID

from agents.runconfig import RunConfig
from bus import keys
from bus.security import (
    SecurityError,
    access_control,
    ca_file,
    ca_key_file,
    dictionary_file,
    node_config,
    node_files,
    with_protocol,
)
from deploy import run_swarm, secure
from deploy.secure import SecureError, init, make_node, write_config, write_configs


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    path = tmp_path_factory.mktemp("k") / "keys"
    init(path, 3, hosts=("rover-lab.local", "10.0.0.7"))
    return path


def mode(path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def cn(c: x509.Certificate) -> str:
    return c.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value


NAMES = ["world", "recorder", "agent-0", "agent-1", "agent-2", "replay", "viewer", "bridge"]


def test_init_makes_a_ca_and_one_certificate_per_node_named_by_role(folder):
    ca = cert(ca_file(folder))
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    made = sorted(p.name for p in (folder / "nodes").iterdir())
    assert made == sorted(NAMES)
    for name in NAMES:
        files = node_files(folder, name)
        c = cert(files.cert)
        assert cn(c) == name
        c.verify_directly_issued_by(ca)  # raises if another key signed it
        assert not c.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    san = cert(node_files(folder, "world").cert).extensions.get_extension_for_class(
        x509.SubjectAlternativeName
    )
    assert {"localhost", "rover-lab.local", "world"} <= set(
        san.value.get_values_for_type(x509.DNSName)
    )
    assert {str(a) for a in san.value.get_values_for_type(x509.IPAddress)} == {
        "127.0.0.1",
        "10.0.0.7",
    }


def test_private_keys_are_the_owners_only_and_the_ca_key_apart(folder):
    assert mode(ca_key_file(folder)) == 0o600
    assert mode(ca_key_file(folder).parent) == 0o700
    assert ca_key_file(folder).parent != node_files(folder, "world").key.parent
    assert mode(dictionary_file(folder)) == 0o600
    for name in NAMES:
        files = node_files(folder, name)
        assert mode(files.key) == 0o600 and mode(files.password) == 0o600, name
        assert mode(files.cert) == 0o644
        assert b"PRIVATE KEY" in files.key.read_bytes()
    assert not list(folder.glob("nodes/*/ca-key.pem"))  # no node holds the CA key
    users = dict(line.split(":", 1) for line in dictionary_file(folder).read_text().splitlines())
    assert sorted(users) == sorted(NAMES)
    assert users["agent-2"] == node_files(folder, "agent-2").password.read_text()


def test_a_second_init_is_refused_and_add_signs_one_more_rover(tmp_path):
    init(tmp_path, 1)
    with pytest.raises(SecureError, match="already holds a CA"):
        init(tmp_path, 1)
    files = make_node(tmp_path, "agent-7")
    cert(files.cert).verify_directly_issued_by(cert(ca_file(tmp_path)))
    assert "agent-7:" in dictionary_file(tmp_path).read_text()
    for bad in ("agent-07", "root", "agent--1", "../world"):
        with pytest.raises(SecureError, match="node name"):
            make_node(tmp_path, bad)


def test_the_command_line(tmp_path, capsys):
    assert secure.main(["init", str(tmp_path / "k"), "--agents", "2"]) == 0
    assert "CA and 7 nodes" in capsys.readouterr().out
    assert secure.main(["init", str(tmp_path / "k"), "--agents", "2"]) == 2
    assert "already holds a CA" in capsys.readouterr().err
    assert secure.main(["add", str(tmp_path / "k"), "agent-2"]) == 0
    assert secure.main(["show", str(tmp_path / "k")]) == 0
    shown = capsys.readouterr().out
    assert "0600 nodes/agent-2/key.pem" in shown and "CN=agent-2" in shown
    RunConfig(run_id="r1", n_agents=3).to_file(tmp_path / "run.json")
    out = tmp_path / "agent-2.json5"
    argv = ["config", str(tmp_path / "k"), "agent-2", "--config", str(tmp_path / "run.json")]
    assert secure.main([*argv, "--out", str(out)]) == 0
    assert mode(out) == 0o600
    zenoh.Config.from_file(str(out))  # Zenoh reads it
    assert secure.main(["add", str(tmp_path / "nowhere"), "agent-0"]) == 2
    assert "no usable CA" in capsys.readouterr().err


def allowed(acl: dict, subject: str, message: str, flow: str, key: str) -> bool:
    """Whether ``acl`` lets ``subject`` do ``message`` on ``key`` (default deny): the
    slow reading of the rules, key expressions matched by Zenoh's own inclusion."""
    ids = {
        s["id"]
        for s in acl["subjects"]
        if subject in s.get("cert_common_names", s.get("usernames", []))
    }
    rules = {r["id"]: r for r in acl["rules"]}
    granted = [rules[r] for p in acl["policies"] if set(p["subjects"]) & ids for r in p["rules"]]
    target = zenoh.KeyExpr(key)
    return any(
        message in r["messages"]
        and flow in r["flows"]
        and r["permission"] == "allow"
        and any(zenoh.KeyExpr(k).includes(target) for k in r["key_exprs"])
        for r in granted
    )


@pytest.mark.parametrize("auth", ["mtls", "usrpwd"])
def test_access_control_grants_each_role_its_own_keys_only(auth):
    run = "r1"
    acl = access_control(run, 3, auth)
    assert acl["enabled"] and acl["default_permission"] == "deny"
    everything = keys.everything(run)
    world_only = [
        keys.sensor(run, 0),
        keys.sensor(run, 1),
        keys.world_state(run),
        keys.world_run(run),
    ]

    def put(who, key):
        return allowed(acl, who, "put", "ingress", key)

    def sub(who, key):
        return allowed(acl, who, "declare_subscriber", "ingress", key)

    # agent 1: its own cmd, telemetry, token; the shared event key; nobody else's
    assert put("agent-1", keys.cmd(run, 1)) and put("agent-1", keys.telemetry(run, 1))
    assert put("agent-1", keys.event(run))
    for j in (0, 2):
        assert not put("agent-1", keys.cmd(run, j)) and not put("agent-1", keys.telemetry(run, j))
        assert not sub("agent-1", keys.sensor(run, j))
        assert not allowed(acl, "agent-1", "liveliness_token", "ingress", keys.agent_token(run, j))
    assert allowed(acl, "agent-1", "liveliness_token", "ingress", keys.agent_token(run, 1))
    assert sub("agent-1", keys.sensor(run, 1)) and sub("agent-1", keys.world_run(run))
    assert allowed(acl, "agent-1", "query", "ingress", keys.world_run(run))
    assert allowed(acl, "agent-1", "reply", "egress", keys.world_run(run))
    assert not allowed(acl, "agent-1", "query", "ingress", keys.world_state(run))
    assert not allowed(acl, "agent-1", "declare_queryable", "ingress", keys.world_run(run))
    assert not sub("agent-1", everything) and not sub("agent-1", keys.world_state(run))
    assert allowed(acl, "agent-1", "put", "egress", keys.sensor(run, 1))
    assert not allowed(acl, "agent-1", "put", "egress", keys.sensor(run, 0))
    # only the world says sensor, world/*: no subject may put them
    for who in ("recorder", "agent-0", "agent-1", "agent-2", "viewer", "bridge", "replay"):
        assert not any(put(who, key) for key in world_only), who
        assert not allowed(acl, who, "liveliness_token", "ingress", keys.world_token(run)), who
    # the recorder hears everything and says nothing but events and its own token
    assert sub("recorder", everything) and allowed(
        acl, "recorder", "put", "egress", keys.cmd(run, 2)
    )
    assert put("recorder", keys.event(run)) and not put("recorder", keys.cmd(run, 0))
    assert allowed(acl, "recorder", "liveliness_token", "ingress", keys.recorder_token(run))
    assert not allowed(acl, "agent-0", "liveliness_token", "ingress", keys.recorder_token(run))
    # the ROS 2 bridge: real rovers' poses in, their velocity commands out, nothing else
    assert put("bridge", keys.pose(run, 2)) and sub("bridge", keys.cmd_vel(run, 2))
    assert not put("bridge", keys.cmd(run, 2)) and not sub("bridge", keys.sensor(run, 2))
    assert not put("agent-2", keys.pose(run, 2)) and not sub("agent-2", keys.cmd_vel(run, 2))
    assert sub("viewer", everything) and not put("viewer", keys.event(run))
    # an agent index beyond the run, the replay tool, another run: nothing
    assert not put("agent-3", keys.cmd(run, 3)) and not sub("replay", everything)
    assert not put("agent-1", keys.cmd("other", 1))


def test_node_configurations(folder):
    world = node_config(folder, "world", "r1", 3)
    tls = world["transport"]["link"]["tls"]
    assert tls["enable_mtls"] and tls["listen_certificate"].endswith("nodes/world/cert.pem")
    assert world["access_control"]["default_permission"] == "deny"
    agent = node_config(folder, "agent-0", "r1", 3)
    assert (
        "access_control" not in agent
        and "listen_certificate" not in agent["transport"]["link"]["tls"]
    )
    assert agent["transport"]["link"]["tls"]["enable_mtls"]
    replay = node_config(folder, "replay", "r1", 3)
    assert "listen_certificate" in replay["transport"]["link"]["tls"]  # its own bus
    assert "access_control" not in replay
    with pytest.raises(SecurityError, match="password"):
        node_config(folder, "agent-0", "r1", 3, auth="usrpwd")
    with pytest.raises(SecurityError, match="auth"):
        node_config(folder, "agent-0", "r1", 3, auth="kerberos")
    assert with_protocol("tcp/10.0.0.7:7447", "mtls") == "tls/10.0.0.7:7447"
    assert with_protocol("tls/10.0.0.7:7447", "usrpwd") == "tcp/10.0.0.7:7447"
    with pytest.raises(SecurityError, match="tcp/ or tls/"):
        with_protocol("udp/10.0.0.7:7447", "mtls")


def test_usrpwd_configurations_hold_the_password_and_are_private(folder, tmp_path):
    config = RunConfig(run_id="r1", n_agents=3)
    paths = write_configs(folder, config, tmp_path, auth="usrpwd")
    assert sorted(paths) == ["agent-0", "agent-1", "agent-2", "recorder", "world"]
    agent = json.loads(paths["agent-1"].read_text())
    assert agent["transport"]["auth"]["usrpwd"] == {
        "user": "agent-1",
        "password": node_files(folder, "agent-1").password.read_text(),
    }
    world = json.loads(paths["world"].read_text())
    assert world["transport"]["auth"]["usrpwd"]["dictionary_file"] == str(dictionary_file(folder))
    assert world["access_control"]["subjects"][0]["usernames"] == ["recorder"]
    assert all(mode(p) == 0o600 for p in paths.values())
    with pytest.raises(SecureError, match="no credentials for agent-3"):
        write_config(folder, "agent-3", config.replace(n_agents=4), tmp_path / "x.json5")


def test_launcher_options(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)

    def run(argv):
        try:
            return run_swarm.main(argv)
        except SystemExit as exc:
            return exc.code

    assert run(["--inproc", "--profile", "secure", "--agents", "2"]) == 2
    assert "--inproc has no bus" in capsys.readouterr().err
    assert (
        run(["--profile", "secure", "--secure-dir", str(tmp_path / "none"), "--agents", "2"]) == 2
    )
    assert "no ca.pem" in capsys.readouterr().err
    init(tmp_path / "k", 2)
    assert run(["--profile", "secure", "--secure-dir", str(tmp_path / "k"), "--agents", "3"]) == 2
    assert "no credentials for agent-2" in capsys.readouterr().err
    assert run(["--secure-dir", str(tmp_path / "k"), "--agents", "2"]) == 2
    assert "needs --profile secure" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists() or not list((tmp_path / "runs").iterdir())


@pytest.mark.parametrize(
    ("node", "crafted", "why"),
    [
        ("agent-1", {"days": (-10, -2)}, "agent-1's certificate expired on "),
        ("recorder", {"days": (2, 10)}, "recorder's certificate is not valid yet: from "),
        ("agent-0", {"ca_folder": "other"}, "agent-0's certificate is signed by another CA"),
        ("agent-1", {"cn": "agent-0"}, "agent-1's certificate is made out to agent-0"),
        (
            "world",
            {"hosts": ["world", "localhost"]},
            "world's certificate is not valid for 127.0.0.1",
        ),
    ],
)
def test_certificate_trouble_names_the_node_and_why(tmp_path, capsys, node, crafted, why):
    keys_dir = tmp_path / "k"
    init(keys_dir, 2)
    if crafted.get("ca_folder"):
        init(tmp_path / "other", 1)
        crafted = {**crafted, "ca_folder": tmp_path / "other"}
    forge(keys_dir, node, **crafted)
    argv = ["--profile", "secure", "--secure-dir", str(keys_dir), "--agents", "2",
            "--out", str(tmp_path / "r.mcap")]  # fmt: skip
    try:
        code = run_swarm.main(argv)
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2 and len(err.splitlines()) == 1, err
    assert f"--secure-dir: {why}" in err and str(node_files(keys_dir, node).cert) in err, err
    assert not (tmp_path / "r.logs").exists()
    forge(keys_dir, node)  # a good one again
    assert secure.check_secure_dir(keys_dir, 2) is None
