"""The access control of a run: what each role may publish, subscribe to and declare, built
from the run's key expressions (:class:`fleet.core.wire.Keys`, the one place they are spelt),
deny by default.

* agent i may subscribe only to ``agent/<i>/obs`` (its pose and the positions its radio sends
  it), publish only ``agent/<i>/cmd`` and ``agent/<i>/stats``, declare only the liveliness
  token ``alive/agent/<i>``, and watch only the world's and the supervisor's tokens; an
  external robot i (``external = true``), with agent i's credentials, may also publish
  ``agent/<i>/pose`` and subscribe to its own ``agent/<i>/cmd``;
* only the world may publish poses and positions (``agent/<i>/obs``), ``world/state``,
  ``world/done`` and ``world/fault``, and declare ``alive/world``;
* only the supervisor may subscribe to everything (``fleet/<run>/**``); it publishes
  ``supervisor/*``;
* the launcher hears the supervisor's reports and the world's end and fault requests, answers
  those (``launcher/fault``) and tells the world of an agent process that ended
  (``launcher/exit``);
* everything else is denied (queries, replies, queryables, other keys, other runs).

Every role may be told which subscriptions exist (egress ``declare_subscriber`` on the run's
keys): that carries no data, and a Zenoh client routes a publication only to subscriptions it
has been told of. The hub (the world, or ``fleet router``) enforces it.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fleet.core.errors import BadInputError
from fleet.core.wire import Keys, check_run_id
from fleet.net.identity import LAUNCHER, SUPERVISOR, WORLD, agent_role, read_checked

if TYPE_CHECKING:
    from fleet.core.config import Scenario

#: role -> flow (``ingress``: from the role to the hub; ``egress``: from the hub to the role)
#: -> Zenoh ACL message -> the key expressions allowed
Permissions = dict[str, dict[str, dict[str, list[str]]]]


def run_keys(run_id: str) -> Keys:
    """The keys of run ``run_id``; ``"*"``: of any run (the key expressions become wildcards)."""
    return Keys(run_id if run_id == "*" else check_run_id(run_id))


def role_permissions(ids: Sequence[int], run_id: str, external: Sequence[int] = ()) -> Permissions:
    """Each role's permissions (see :data:`Permissions`), every key expression taken from
    :class:`~fleet.core.wire.Keys`. ``run_id`` ``"*"``: any run. ``external``: the agents
    that are real robots: each may also publish its pose and hear its own commands (the
    robot executes them), with its agent's credentials."""
    k = run_keys(run_id)
    everything = [k.all]
    alive_hub = [k.alive_world, k.alive_supervisor]
    perms: Permissions = {
        WORLD: {
            "ingress": {
                "put": [*(k.obs(i) for i in ids), k.state, k.done, k.fault_req],
                "declare_subscriber": [
                    k.cmd_all,
                    k.ack,
                    k.fault_ack,
                    k.exited,
                    *(k.pose(i) for i in external),
                ],
                "liveliness_token": [k.alive_world],
                "declare_liveliness_subscriber": [k.alive_all],
            },
            "egress": {
                "put": [
                    *(k.cmd(i) for i in ids),
                    *(k.pose(i) for i in external),
                    k.ack,
                    k.fault_ack,
                    k.exited,
                ],
                "declare_subscriber": everything,
                "liveliness_token": [k.alive_all],
            },
        },
        SUPERVISOR: {
            "ingress": {
                "put": [k.supervisor_all],
                "declare_subscriber": everything,
                "liveliness_token": [k.alive_supervisor],
                "declare_liveliness_subscriber": [k.alive_all],
            },
            "egress": {
                "put": everything,
                "declare_subscriber": everything,
                "liveliness_token": [k.alive_all],
            },
        },
        LAUNCHER: {
            "ingress": {
                "put": [k.fault_ack, k.exited],
                "declare_subscriber": [k.supervisor_all, k.done, k.fault_req],
                "declare_liveliness_subscriber": [k.alive_all],
            },
            "egress": {
                "put": [k.supervisor_all, k.done, k.fault_req],
                "declare_subscriber": everything,
                "liveliness_token": [k.alive_all],
            },
        },
    }
    for i in ids:
        robot = i in external
        perms[agent_role(i)] = {
            "ingress": {
                "put": [k.cmd(i), k.stats(i), *([k.pose(i)] if robot else [])],
                "declare_subscriber": [k.obs(i), *([k.cmd(i)] if robot else [])],
                "liveliness_token": [k.alive_agent(i)],
                "declare_liveliness_subscriber": alive_hub,
            },
            "egress": {
                "put": [k.obs(i), *([k.cmd(i)] if robot else [])],
                "declare_subscriber": everything,
                "liveliness_token": alive_hub,
            },
        }
    return perms


def access_control(ids: Sequence[int], run_id: str, external: Sequence[int] = ()) -> dict[str, Any]:
    """Zenoh's ``access_control`` section for a fleet with these agent ids and this run id:
    deny by default, and one subject (common name and user name both the role) and one policy
    per role, with the rules of :func:`role_permissions`."""
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for role, flows in role_permissions(ids, run_id, external).items():
        subjects.append({"id": role, "cert_common_names": [role], "usernames": [role]})
        ids_of_role = []
        for flow, messages in flows.items():
            for message, key_exprs in messages.items():
                rid = f"{role} {flow} {message}"
                rules.append(
                    {
                        "id": rid,
                        "permission": "allow",
                        "flows": [flow],
                        "messages": [message],
                        "key_exprs": list(key_exprs),
                    }
                )
                ids_of_role.append(rid)
        policies.append({"id": role, "rules": ids_of_role, "subjects": [role]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def acl_text(sc: Scenario, run_id: str, source: str = "") -> str:
    """``fleet acl``: a Zenoh JSON5 config holding the run's access control, for review or for
    a router of one's own (its TLS and auth settings: docs/security.md)."""
    head = [
        f"// fleet acl {source}".rstrip(),
        f"// the access control of run {run_id!r} (scenario {sc.run.name!r}, agents "
        f"{', '.join(map(str, sc.ids))}); deny by default",
        "// a role is named by its certificate's common name and its user name, both the role",
    ]
    return "\n".join(head) + "\n" + render_acl(access_control(sc.ids, run_id, sc.external))


def render_acl(acl: Mapping[str, Any]) -> str:
    """``{"access_control": acl}`` as JSON (valid JSON5), one rule, subject or policy a line."""
    entries = []
    for k, v in acl.items():
        if isinstance(v, list):
            items = ",\n".join(f"      {json.dumps(item)}" for item in v)
            entries.append(f"    {json.dumps(k)}: [\n{items}\n    ]")
        else:
            entries.append(f"    {json.dumps(k)}: {json.dumps(v)}")
    return '{\n  "access_control": {\n' + ",\n".join(entries) + "\n  }\n}\n"


def load_acl_file(path: Path) -> dict[str, Any]:
    """The ``access_control`` section of an ``acl.json5`` that :func:`fleet.net.pki.make_keys`
    wrote (JSON, after its ``//`` comment lines)."""
    text = read_checked(path, private=False).decode("utf-8", "replace")
    body = "\n".join(ln for ln in text.splitlines() if not ln.lstrip().startswith("//"))
    try:
        acl = json.loads(body)["access_control"]
    except (ValueError, KeyError, TypeError) as err:
        raise BadInputError(f"{str(path)!r}: not an access control file ({err})") from None
    if not isinstance(acl, dict):
        raise BadInputError(f"{str(path)!r}: access_control is not a table")
    return acl
