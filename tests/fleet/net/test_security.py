"""fleet.net's security (identity, pki, acl, origin): the ACL generated from a scenario, the
credentials and their checks, the Zenoh settings of a secure session and the origin tags. Pure:
no session is opened here (the real sessions are in tests/system/test_secure.py)."""

from __future__ import annotations

import argparse
import datetime as dt
import inspect
import json
import os
import re
import shutil
import stat
from collections.abc import Iterator, Sequence
from pathlib import Path

import pytest
import zenoh

from fleet.core.config import Scenario, load_scenario
from fleet.core.errors import BadInputError
from fleet.core.wire import Keys
from fleet.net.acl import access_control, acl_text, load_acl_file, role_permissions
from fleet.net.identity import (
    ACL_FILE,
    CERT_FILE,
    HUBS,
    IDENTITY,
    KEY_FILE,
    LAUNCHER,
    MANIFEST,
    ORIGIN_FILE,
    PASSWORD_FILE,
    ROUTER,
    SUPERVISOR,
    USERS_FILE,
    WORLD,
    agent_role,
    check_endpoints,
    load_credentials,
    role_dir,
    roles_of,
    session_settings,
)
from fleet.net.origin import Origin, derive_origin
from fleet.net.pki import make_keys
from fleet.net.session import ZenohOptions, add_zenoh_arguments, make_config

ROOT = Path(__file__).resolve().parents[3]
PAPER = ROOT / "configs" / "paper.toml"
RUN = "paper"


@pytest.fixture(scope="module")
def sc() -> Scenario:
    return load_scenario(PAPER)


@pytest.fixture(scope="module")
def keyset(sc: Scenario, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("keys") / "k"
    make_keys(sc, out, days=30, hosts=["10.77.0.1", "world.lan"])
    return out


@pytest.fixture
def copy(keyset: Path, tmp_path: Path) -> Iterator[Path]:
    """A copy of the key set to break (modes kept)."""
    dst = tmp_path / "k"
    shutil.copytree(keyset, dst)
    yield dst


# ---- the ACL -------------------------------------------------------------------------------


def allowed(ids: tuple[int, ...], role: str, flow: str, message: str, key: str) -> bool:
    """Zenoh's decision for a role (deny by default): an allow rule whose key expression
    includes the message's (zenoh's own ``includes``)."""
    acl = access_control(ids, RUN)
    rules = {r["id"]: r for r in acl["rules"]}
    subjects = {s["id"]: s for s in acl["subjects"]}
    assert acl["default_permission"] == "deny" and acl["enabled"] is True
    for pol in acl["policies"]:
        if not any(
            subjects[s]["cert_common_names"] == [role] and subjects[s]["usernames"] == [role]
            for s in pol["subjects"]
        ):
            continue
        for rid in pol["rules"]:
            r = rules[rid]
            assert r["permission"] == "allow"
            if (
                flow in r["flows"]
                and message in r["messages"]
                and any(zenoh.KeyExpr(k).includes(zenoh.KeyExpr(key)) for k in r["key_exprs"])
            ):
                return True
    return False


F = f"fleet/{RUN}"
ALL_MESSAGES = (
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
)


def test_an_agent_hears_only_its_own_keys_and_sends_only_its_own(sc: Scenario) -> None:
    ids = sc.ids
    for i in ids:
        me = agent_role(i)
        own = f"{F}/agent/{i}"
        assert allowed(ids, me, "ingress", "declare_subscriber", f"{own}/obs")
        assert allowed(ids, me, "egress", "put", f"{own}/obs")
        assert allowed(ids, me, "ingress", "put", f"{own}/cmd")
        assert allowed(ids, me, "ingress", "put", f"{own}/stats")
        assert allowed(ids, me, "ingress", "liveliness_token", f"{F}/alive/agent/{i}")
        for key in (f"{F}/alive/world", f"{F}/alive/supervisor"):
            assert allowed(ids, me, "ingress", "declare_liveliness_subscriber", key)
            assert allowed(ids, me, "egress", "liveliness_token", key)
        for j in ids:
            if j == i:
                continue
            other = f"{F}/agent/{j}"
            assert not allowed(ids, me, "ingress", "declare_subscriber", f"{other}/obs")
            assert not allowed(ids, me, "egress", "put", f"{other}/obs")
            assert not allowed(ids, me, "egress", "put", f"{other}/cmd")
            assert not allowed(ids, me, "ingress", "put", f"{other}/cmd")
            assert not allowed(ids, me, "ingress", "put", f"{other}/stats")
            assert not allowed(ids, me, "ingress", "liveliness_token", f"{F}/alive/agent/{j}")
            assert not allowed(ids, me, "egress", "liveliness_token", f"{F}/alive/agent/{j}")
        # no wildcard subscription: not to the run, not to every agent's observations
        for wide in (f"{F}/**", f"{F}/agent/*/obs", f"{F}/agent/**", "**", f"{F}/world/state"):
            assert not allowed(ids, me, "ingress", "declare_subscriber", wide)
            assert not allowed(ids, me, "egress", "put", wide)
        assert not allowed(ids, me, "ingress", "declare_liveliness_subscriber", f"{F}/alive/**")
        assert not allowed(ids, me, "ingress", "liveliness_token", f"{F}/alive/world")


def test_only_the_world_publishes_poses_positions_state_and_done(sc: Scenario) -> None:
    ids = sc.ids
    world_keys = [f"{F}/agent/{i}/obs" for i in ids] + [
        f"{F}/world/state",
        f"{F}/world/done",
        f"{F}/world/fault",
    ]
    for role in roles_of(ids):
        for key in world_keys:
            assert allowed(ids, role, "ingress", "put", key) == (role == WORLD), (role, key)
        assert allowed(ids, role, "ingress", "liveliness_token", f"{F}/alive/world") == (
            role == WORLD
        )


def test_only_the_supervisor_subscribes_to_everything(sc: Scenario) -> None:
    ids = sc.ids
    for role in roles_of(ids):
        assert allowed(ids, role, "ingress", "declare_subscriber", f"{F}/**") == (
            role == SUPERVISOR
        ), role
        assert allowed(ids, role, "egress", "put", f"{F}/agent/1/obs") == (
            role in (SUPERVISOR, agent_role(1))
        ), role


def test_everything_else_is_denied(sc: Scenario) -> None:
    ids = sc.ids
    for role in (*roles_of(ids), "agent-99", "nobody"):
        for flow in ("ingress", "egress"):
            for msg in ("delete", "query", "reply", "declare_queryable", "liveliness_query"):
                assert not allowed(ids, role, flow, msg, f"{F}/**"), (role, flow, msg)
                assert not allowed(ids, role, flow, msg, f"{F}/agent/1/obs")
            # another run, and anything outside the run
            for msg in ALL_MESSAGES:
                assert not allowed(ids, role, flow, msg, "fleet/other/agent/1/obs")
                assert not allowed(ids, role, flow, msg, "elsewhere/x")
    # a router is a hub: it has no rules of its own; an unknown agent has none either
    for msg in ALL_MESSAGES:
        assert not allowed(ids, ROUTER, "ingress", msg, f"{F}/agent/1/obs")
        assert not allowed(ids, "agent-99", "ingress", msg, f"{F}/agent/99/cmd")


def test_the_launcher_hears_the_reports_and_answers_faults(sc: Scenario) -> None:
    ids = sc.ids
    for key in (f"{F}/supervisor/*", f"{F}/world/done", f"{F}/world/fault"):
        assert allowed(ids, LAUNCHER, "ingress", "declare_subscriber", key)
    assert allowed(ids, LAUNCHER, "ingress", "put", f"{F}/launcher/fault")
    assert not allowed(ids, LAUNCHER, "ingress", "put", f"{F}/agent/1/cmd")
    assert not allowed(ids, LAUNCHER, "egress", "put", f"{F}/agent/1/obs")


def test_every_subject_is_named_by_certificate_and_user_both() -> None:
    acl = access_control((1, 2), RUN)
    assert {s["id"] for s in acl["subjects"]} == set(roles_of((1, 2))) - {ROUTER}
    for s in acl["subjects"]:
        assert s["cert_common_names"] == [s["id"]] and s["usernames"] == [s["id"]]
        assert set(s) == {"id", "cert_common_names", "usernames"}  # no interface wildcard
    assert len({r["id"] for r in acl["rules"]}) == len(acl["rules"])


def test_any_run_and_a_bad_run_id() -> None:
    perms = role_permissions((1,), "*")
    assert perms[agent_role(1)]["ingress"]["put"] == [
        "fleet/*/agent/1/cmd",
        "fleet/*/agent/1/stats",
    ]
    with pytest.raises(BadInputError, match="--run-id"):
        access_control((1,), "bad/run")


def test_an_external_robot_may_publish_its_pose_and_hear_its_commands() -> None:
    perms = role_permissions((1, 2), RUN, external=(2,))
    k = Keys(RUN)
    robot, other = perms[agent_role(2)], perms[agent_role(1)]
    assert robot["ingress"]["put"] == [k.cmd(2), k.stats(2), k.pose(2)]
    assert robot["ingress"]["declare_subscriber"] == [k.obs(2), k.cmd(2)]
    assert robot["egress"]["put"] == [k.obs(2), k.cmd(2)]
    assert k.pose(1) not in other["ingress"]["put"] and k.pose(2) not in other["ingress"]["put"]
    assert other["egress"]["put"] == [k.obs(1)]
    world = perms[WORLD]
    assert k.pose(2) in world["ingress"]["declare_subscriber"]
    assert k.pose(2) in world["egress"]["put"] and k.pose(1) not in world["egress"]["put"]
    assert role_permissions((1, 2), RUN) == role_permissions((1, 2), RUN, external=())


def spelt_by_keys(keys: Keys, ids: Sequence[int]) -> set[str]:
    """Every key expression :class:`Keys` spells for a run with these agents: each of its
    string properties, and each per-agent method for every agent."""
    out = set()
    for name, attr in vars(Keys).items():
        if isinstance(attr, property):
            value = getattr(keys, name)
            if isinstance(value, str):
                out.add(value)
        elif callable(attr) and not name.startswith("_"):
            params = list(inspect.signature(attr).parameters.values())[1:]
            if [p.annotation for p in params] == ["int"]:
                out.update(getattr(keys, name)(i) for i in ids)
    return out


def matches(expr: str, key: str) -> bool:
    """Does Zenoh key expression ``expr`` (``*``: one chunk, ``**``: any) take ``key``?"""
    chunks = [".*" if c == "**" else "[^/]+" if c == "*" else re.escape(c) for c in expr.split("/")]
    return re.fullmatch("/".join(chunks).replace("/.*", "(/.*)?"), key) is not None


@pytest.mark.parametrize("run_id", ["paper", "*"])
def test_every_allowed_key_is_one_that_the_wire_keys_spell(sc: Scenario, run_id: str) -> None:
    # the ACL is built from wire.Keys, so renaming a key there renames it here; an ACL that
    # spelt a key by hand would show here as a key Keys does not spell
    spelt = spelt_by_keys(Keys(run_id), sc.ids)
    assert Keys(run_id).obs(3) in spelt and Keys(run_id).alive_world in spelt
    allowed = set()
    for role, flows in role_permissions(sc.ids, run_id).items():
        for flow, messages in flows.items():
            for message, exprs in messages.items():
                assert set(exprs) <= spelt, (role, flow, message, set(exprs) - spelt)
                allowed.update(exprs)
    # and every key of the run is allowed to someone (itself or under a wildcard): none is
    # left out of the ACL
    covered = {key for key in spelt if any(matches(e, key) for e in allowed)}
    assert spelt - covered == set()


def test_acl_text_is_a_zenoh_config(sc: Scenario) -> None:
    text = acl_text(sc, "r-1", "configs/paper.toml")
    assert text.startswith("// fleet acl configs/paper.toml")
    zenoh.Config.from_json5(text)  # Zenoh reads it as it is
    body = "\n".join(ln for ln in text.splitlines() if not ln.startswith("//"))
    assert "fleet/r-1/agent/1/obs" in body and "fleet/paper/" not in body


# ---- making the credentials ------------------------------------------------------------------


def test_keys_layout_and_modes(keyset: Path, sc: Scenario) -> None:
    assert stat.S_IMODE(keyset.stat().st_mode) == 0o700
    manifest = json.loads((keyset / MANIFEST).read_text())
    assert manifest["roles"] == roles_of(sc.ids)
    assert manifest["agents"] == list(sc.ids)
    for role in roles_of(sc.ids):
        d = keyset / role
        assert stat.S_IMODE(d.stat().st_mode) == 0o700, d
        files = {p.name for p in d.iterdir()}
        want = {IDENTITY, "ca.pem", CERT_FILE, KEY_FILE, PASSWORD_FILE}
        if role not in (ROUTER, LAUNCHER):
            want.add(ORIGIN_FILE)
        if role in HUBS:
            want.add(USERS_FILE)
        if role == ROUTER:
            want.add(ACL_FILE)
        assert files == want, (role, files)
        for p in d.iterdir():
            assert stat.S_IMODE(p.stat().st_mode) == 0o600, p
    for p in keyset.iterdir():
        if p.is_file():
            assert stat.S_IMODE(p.stat().st_mode) == 0o600, p
    # no CA private key anywhere
    for p in keyset.rglob("*"):
        if p.is_file():
            assert b"PRIVATE KEY" not in p.read_bytes() or p.name == KEY_FILE, p


def test_certificates_say_who_may_serve(keyset: Path) -> None:
    from cryptography import x509
    from cryptography.x509.oid import ExtendedKeyUsageOID

    for role in (WORLD, ROUTER, SUPERVISOR, agent_role(1)):
        cert = x509.load_pem_x509_certificate((keyset / role / CERT_FILE).read_bytes())
        eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert ExtendedKeyUsageOID.CLIENT_AUTH in eku
        assert (ExtendedKeyUsageOID.SERVER_AUTH in eku) == (role in HUBS), role
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        names = [str(v) for v in san.get_values_for_type(x509.DNSName)]
        ips = [str(v) for v in san.get_values_for_type(x509.IPAddress)]
        if role in HUBS:
            assert {"localhost", "world.lan"} <= set(names)
            assert {"127.0.0.1", "10.77.0.1"} <= set(ips)
        else:
            assert names == [role] and ips == []
    users = (keyset / WORLD / USERS_FILE).read_text().splitlines()
    assert [u.split(":")[0] for u in users] == roles_of((1, 2, 3, 4))
    assert (keyset / WORLD / USERS_FILE).read_bytes() == (keyset / ROUTER / USERS_FILE).read_bytes()


def test_keys_refuse_a_used_directory_and_bad_options(sc: Scenario, tmp_path: Path) -> None:
    (tmp_path / "used").mkdir()
    (tmp_path / "used" / "x").write_text("")
    with pytest.raises(BadInputError, match="not an empty directory"):
        make_keys(sc, tmp_path / "used")
    with pytest.raises(BadInputError, match="--days"):
        make_keys(sc, tmp_path / "a", days=0)
    with pytest.raises(BadInputError, match="--host: 'bad host'"):
        make_keys(sc, tmp_path / "b", hosts=["bad host"])
    with pytest.raises(BadInputError, match="--run-id"):
        make_keys(sc, tmp_path / "c", run_id="no/slash")
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
    (tmp_path / "empty").mkdir(mode=0o755)
    make_keys(sc, tmp_path / "empty", days=1)  # an empty directory is fine, and made private
    assert stat.S_IMODE((tmp_path / "empty").stat().st_mode) == 0o700


# ---- loading and checking them ---------------------------------------------------------------


def test_load_every_role_from_the_set_or_its_own_directory(keyset: Path, sc: Scenario) -> None:
    for role in roles_of(sc.ids):
        c = load_credentials(keyset, role)
        assert c.role == c.user == role and c.dir == keyset / role
        assert c.hub == (role in HUBS) and (c.users is not None) == (role in HUBS)
        assert (c.origin is None) == (role in (ROUTER, LAUNCHER))
        assert "10.77.0.1" in c.hub_names
        assert load_credentials(keyset / role, role) == c  # the role's directory alone
    assert load_credentials(keyset, ROUTER).acl == keyset / ROUTER / ACL_FILE
    acl = load_acl_file(keyset / ROUTER / ACL_FILE)
    assert acl == access_control(sc.ids, sc.run.name)


def test_missing_credentials_name_the_file(copy: Path, keyset: Path, tmp_path: Path) -> None:
    with pytest.raises(BadInputError, match="no such directory"):
        role_dir(tmp_path / "nowhere", WORLD)
    with pytest.raises(BadInputError, match=r"agent-9/identity\.json'?: no such file"):
        load_credentials(copy, agent_role(9))
    for name in (CERT_FILE, KEY_FILE, PASSWORD_FILE, ORIGIN_FILE, "ca.pem"):
        (copy / agent_role(2) / name).unlink()
        with pytest.raises(BadInputError, match=rf"agent-2/{name}'?: missing"):
            load_credentials(copy, agent_role(2))
        shutil.copy2(keyset / agent_role(2) / name, copy / agent_role(2))
    (copy / WORLD / USERS_FILE).unlink()
    with pytest.raises(BadInputError, match=r"world/users\.txt'?: missing"):
        load_credentials(copy, WORLD)


def test_another_roles_credentials_are_refused(copy: Path) -> None:
    with pytest.raises(BadInputError, match="agent-2's credentials, not agent-1's"):
        load_credentials(copy / agent_role(2), agent_role(1))
    # a certificate of another role put in this one's place
    shutil.copy2(copy / agent_role(2) / CERT_FILE, copy / agent_role(1) / CERT_FILE)
    with pytest.raises(
        BadInputError, match=r"agent-1/cert\.pem'?: the certificate is \['agent-2'\]"
    ):
        load_credentials(copy, agent_role(1))


def test_a_key_that_is_not_the_certificates(copy: Path) -> None:
    shutil.copy2(copy / agent_role(2) / KEY_FILE, copy / agent_role(1) / KEY_FILE)
    with pytest.raises(BadInputError, match=r"agent-1/key\.pem'?: not the private key"):
        load_credentials(copy, agent_role(1))
    (copy / agent_role(1) / KEY_FILE).write_text("not a key")
    with pytest.raises(BadInputError, match=r"agent-1/key\.pem'?: not an unencrypted PEM"):
        load_credentials(copy, agent_role(1))


def test_too_open_files_are_refused(copy: Path) -> None:
    for name in (KEY_FILE, PASSWORD_FILE, ORIGIN_FILE):
        p = copy / agent_role(3) / name
        os.chmod(p, 0o644)
        with pytest.raises(
            BadInputError, match=rf"agent-3/{name}'?: permissions 0644 are too open"
        ):
            load_credentials(copy, agent_role(3))
        os.chmod(p, 0o600)
    load_credentials(copy, agent_role(3))


def test_a_certificate_of_another_ca_is_refused(copy: Path, sc: Scenario, tmp_path: Path) -> None:
    other = tmp_path / "other"
    make_keys(sc, other, days=1)
    shutil.copy2(other / agent_role(1) / CERT_FILE, copy / agent_role(1) / CERT_FILE)
    shutil.copy2(other / agent_role(1) / KEY_FILE, copy / agent_role(1) / KEY_FILE)
    with pytest.raises(BadInputError, match=r"agent-1/cert\.pem'?: not signed by the CA in"):
        load_credentials(copy, agent_role(1))
    # the other set's own directory is consistent: only the hub, by its CA, can refuse it
    assert load_credentials(other / agent_role(1), agent_role(1)).role == agent_role(1)


def test_expired_and_not_yet_valid_certificates(sc: Scenario, tmp_path: Path) -> None:
    now = dt.datetime.now(dt.UTC)
    old = tmp_path / "old"
    make_keys(
        sc, old, not_before=now - dt.timedelta(days=10), not_after=now - dt.timedelta(hours=1)
    )
    with pytest.raises(BadInputError, match=r"world/ca\.pem'?: the CA certificate expired on"):
        load_credentials(old, WORLD, now=now + dt.timedelta(days=2))
    with pytest.raises(BadInputError, match=r"agent-1/cert\.pem'?: the certificate expired on"):
        load_credentials(old, agent_role(1))  # the CA is valid a day longer than the roles
    young = tmp_path / "young"
    make_keys(
        sc, young, not_before=now + dt.timedelta(days=3), not_after=now + dt.timedelta(days=9)
    )
    with pytest.raises(BadInputError, match=r"ca\.pem'?: the CA certificate is not valid before"):
        load_credentials(young, agent_role(1))
    assert load_credentials(young, agent_role(1), now=now + dt.timedelta(days=4)).role


def test_bad_files_name_themselves(copy: Path) -> None:
    (copy / agent_role(1) / CERT_FILE).write_text("junk")
    with pytest.raises(BadInputError, match=r"agent-1/cert\.pem'?: not a PEM certificate"):
        load_credentials(copy, agent_role(1))
    (copy / agent_role(2) / ORIGIN_FILE).write_text("abc\n")
    with pytest.raises(BadInputError, match=r"agent-2/origin\.key'?: not an origin key"):
        load_credentials(copy, agent_role(2))
    (copy / agent_role(3) / PASSWORD_FILE).write_text("a:b\n")
    with pytest.raises(BadInputError, match=r"agent-3/password'?: not a password"):
        load_credentials(copy, agent_role(3))
    (copy / agent_role(4) / IDENTITY).write_text("{")
    with pytest.raises(BadInputError, match=r"agent-4/identity\.json'?: not a fleet identity"):
        load_credentials(copy, agent_role(4))
    (copy / WORLD / USERS_FILE).write_text("supervisor:x\n")
    with pytest.raises(BadInputError, match=r"world/users\.txt'?: no entry for world"):
        load_credentials(copy, WORLD)


# ---- the Zenoh settings ----------------------------------------------------------------------


def test_session_settings_of_a_client_and_of_a_hub(keyset: Path) -> None:
    agent = load_credentials(keyset, agent_role(1))
    got = dict(session_settings(agent, hub=False, connect=["tls/10.77.0.1:7447"]))
    assert got["transport/link/protocols"] == ["tls"]
    tls = got["transport/link/tls"]
    assert tls["enable_mtls"] is True and tls["verify_name_on_connect"] is True
    assert tls["connect_certificate"] == str(keyset / agent_role(1) / CERT_FILE)
    assert "listen_certificate" not in tls
    assert got["transport/auth/usrpwd"] == {"user": agent_role(1), "password": agent.password}
    assert "access_control" not in got
    # an address the hub certificate does not hold: the CA and serverAuth vouch for the hub
    other = dict(session_settings(agent, hub=False, connect=["tls/10.9.9.9:7447"]))
    assert other["transport/link/tls"]["verify_name_on_connect"] is False
    with pytest.raises(BadInputError, match="may not serve"):
        session_settings(agent, hub=True)
    world = load_credentials(keyset, WORLD)
    acl = access_control((1, 2, 3, 4), RUN)
    hub = dict(session_settings(world, hub=True, acl=acl))
    assert hub["transport/link/tls"]["listen_certificate"] == str(keyset / WORLD / CERT_FILE)
    assert hub["transport/auth/usrpwd"]["dictionary_file"] == str(keyset / WORLD / USERS_FILE)
    assert hub["access_control"] == acl


def _opts(argv: list[str], role: str) -> ZenohOptions:
    p = argparse.ArgumentParser()
    add_zenoh_arguments(p)
    return ZenohOptions.from_args(p.parse_args(argv), role=role)


def test_secure_zenoh_configs(keyset: Path) -> None:
    ep = "tls/127.0.0.1:7447"
    opts = _opts(["--mode", "client", "--connect", ep, "--secure", str(keyset)], agent_role(2))
    assert opts.secure is not None and opts.secure.role == agent_role(2)
    conf = make_config(opts)
    assert json.loads(conf.get_json("transport/link/protocols")) == ["tls"]
    assert json.loads(conf.get_json("transport/auth/usrpwd/user")) == agent_role(2)
    assert json.loads(conf.get_json("transport/link/tls/verify_name_on_connect")) is True
    hub = _opts(["--mode", "router", "--listen", ep, "--secure", str(keyset)], WORLD)
    import dataclasses

    conf = make_config(dataclasses.replace(hub, access_control=access_control((1,), RUN)))
    assert json.loads(conf.get_json("access_control/default_permission")) == "deny"
    with pytest.raises(BadInputError, match="access control, and none was given"):
        make_config(hub)  # a secure router always enforces one
    for argv, match in (
        (["--mode", "client", "--connect", "tcp/127.0.0.1:7447"], "--connect: 'tcp/"),
        (["--mode", "router", "--listen", "tcp/127.0.0.1:7447"], "--listen: 'tcp/"),
        (["--mode", "peer", "--connect", ep], "a peer has no router"),
    ):
        o = _opts([*argv, "--secure", str(keyset)], agent_role(1))
        with pytest.raises(BadInputError, match=match):
            make_config(o)
    with pytest.raises(BadInputError, match="no role"):
        _opts(["--secure", str(keyset)], None)  # type: ignore[arg-type]
    with pytest.raises(BadInputError, match="--secure: no such directory"):
        _opts(["--secure", str(keyset / "nowhere")], WORLD)
    check_endpoints("--connect", ["tls/h:1"])


# ---- origin tags -----------------------------------------------------------------------------


def test_origin_tags(keyset: Path) -> None:
    world = Origin.of(load_credentials(keyset, WORLD), (1, 2, 3, 4))
    a1 = Origin.of(load_credentials(keyset, agent_role(1)))
    sup = Origin.of(load_credentials(keyset, SUPERVISOR))
    assert world is not None and a1 is not None and sup is not None
    assert Origin.of(load_credentials(keyset, ROUTER)) is None
    key, data = f"{F}/agent/1/obs", b"payload"
    tag = world.tag(agent_role(1), key, data)
    assert a1.valid(agent_role(1), key, data, tag)
    assert not a1.valid(agent_role(1), key, data + b"x", tag)  # another payload
    assert not a1.valid(agent_role(1), f"{F}/agent/2/obs", data, tag)  # another key
    assert not a1.valid(agent_role(1), key, data, None)  # untagged
    assert not a1.valid(agent_role(1), key, data, tag[:-1])
    assert not a1.valid(agent_role(2), key, data, tag)  # a key this agent does not hold
    # agent 2 cannot make agent 1's tags, the supervisor's are its own
    assert world.tag(agent_role(2), key, data) != tag
    st = world.tag(SUPERVISOR, f"{F}/world/state", data)
    assert sup.valid(SUPERVISOR, f"{F}/world/state", data, st)
    assert not sup.valid(SUPERVISOR, f"{F}/world/state", data, a1.tag(agent_role(1), key, data))
    # an agent's command, checked by the world
    cmd = a1.tag(agent_role(1), f"{F}/agent/1/cmd", b"c")
    assert world.valid(agent_role(1), f"{F}/agent/1/cmd", b"c", cmd)
    # a long payload (hashed piece by piece, so as never to release the GIL) has the same tag
    # as keyed BLAKE2b of it in one go
    import hashlib

    big = bytes(range(256)) * 40
    own = bytes.fromhex((keyset / agent_role(1) / ORIGIN_FILE).read_text().strip())
    one_go = hashlib.blake2b(
        key.encode() + b"\x00" + big, key=own, digest_size=16, person=b"fleet origin"
    ).digest()
    assert a1.tag(agent_role(1), key, big) == one_go
    assert a1.valid(agent_role(1), key, big, one_go)
    assert not a1.valid(agent_role(1), key, big[:-1] + b"!", one_go)
    root = bytes.fromhex((keyset / WORLD / ORIGIN_FILE).read_text().strip())
    assert derive_origin(root, agent_role(1)).hex() == (
        (keyset / agent_role(1) / ORIGIN_FILE).read_text().strip()
    )
