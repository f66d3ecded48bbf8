"""Who may do what on a split deployment (onboard + ground), and the zenoh settings that enforce it.

Two hosts, two routers (see docs/deploy.md):

- **onboard**: the control loop (sim or driver, detector, controller) on a loopback TCP endpoint,
  plus a TLS listener (the "link") for the ground. Its router checks user/password on every
  session (``transport/auth/usrpwd``) and applies :func:`acl` for role ``onboard``.
- **ground**: a router that connects to the onboard link over TLS (user ``ground``), and listens on
  loopback TCP for the operator's tools (users ``operator`` and ``observer``).

Users (one dictionary file per router, ``user:password`` lines, made by :mod:`services.common.certs`):

- the on-board services, one user each (:data:`SERVICE_USERS`: ``robot`` the sim, ``camera``,
  ``vehicle``, ``detector``, ``controller``, ``supervisor``, ``tools``), each allowed only what its
  role needs by :data:`GRANTS` (least privilege: a compromised detector cannot put ``cmd_vel``);
- ``ground``: the ground router's link to the onboard one; the operator's rights (no more: a
  stolen ground station cannot put ``cmd_vel`` or ``camera/*``, nor serve ``servo/goal``).
- ``operator``: reads every stream, queries the read-only services, and queries ``servo/goal``,
  ``servo/cancel``, ``servo/params`` and ``sim/reset``.
- ``observer``: reads only.

The access-control list denies by default and allows by key expression (zenoh's ``access_control``:
a rule allows a message when its key expression *includes* the message's, so a wildcard ``get`` on
``ibvs/uav/**`` from the ground is denied, it would reach ``servo/goal``). Nobody off board may
``put`` anything, declare a queryable or a liveliness token, or reply to a query. Verified facts of
zenoh 1.10: a refused password or none fails ``zenoh.open``; a denied ``put`` never reaches a
subscriber while allowed keys pass; deny rules take precedence over allow rules.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

ROLES = ("onboard", "ground")
# -- least privilege (issue 27): one credential per service, each allowed what its role needs --------

# The roles, and the users (one credential each) that hold them. ``robot`` is the sim: one process
# that is both the camera and the vehicle (docs/robot.md); a camera driver and an autopilot driver
# (mavlink, ros2) log in as ``camera`` and ``vehicle``. ``supervisor`` is `ibvs up`'s own session (it
# ends a dead controller's goal with ABORTED); ``tools`` every `ibvs` command of the same user, the
# web view, Foxglove, the recorder.
CAMERA, VEHICLE, DETECTOR, CONTROLLER, SUPERVISOR, TOOLS = (
    "camera", "vehicle", "detector", "controller", "supervisor", "tools")
SERVICE_ROLES = (CAMERA, VEHICLE, DETECTOR, CONTROLLER, SUPERVISOR, TOOLS)
SERVICE_USERS: dict[str, tuple[str, ...]] = {
    "robot": (CAMERA, VEHICLE), CAMERA: (CAMERA,), VEHICLE: (VEHICLE,), DETECTOR: (DETECTOR,),
    CONTROLLER: (CONTROLLER,), SUPERVISOR: (SUPERVISOR,), TOOLS: (TOOLS,)}
ANYONE = SERVICE_ROLES

# THE table: which roles may do what on each key of schemas/keys.py (by its `Keys` attribute, so a
# renamed key is renamed here too, and tests/deploy/test_trust.py fails when a key is missing):
# ``put`` publish samples; ``serve`` declare the queryable and reply; ``ask`` query it.
# Everything not here is denied. Every local session may read every stream and watch liveliness.
GRANTS: dict[str, dict[str, tuple[str, ...]]] = {
    "put": {
        "camera_image": (CAMERA,), "camera_info": (CAMERA,),
        "imu": (VEHICLE,), "state": (VEHICLE,), "robot_info": (VEHICLE,),
        "tags": (DETECTOR,),
        "cmd_vel": (CONTROLLER,), "servo_feedback": (CONTROLLER,),
        "servo_result": (CONTROLLER, SUPERVISOR),  # the supervisor: a dead controller's goal ABORTED
    },
    "serve": {
        "camera_info": (CAMERA,),
        "robot_info": (VEHICLE,), "command_lease": (VEHICLE,), "command_takeover": (VEHICLE,),
        "vehicle_command": (VEHICLE,), "sim_reset": (VEHICLE,), "sim_world": (VEHICLE,),
        "sim_resume": (VEHICLE,),
        "servo_goal": (CONTROLLER,), "servo_cancel": (CONTROLLER,), "servo_status": (CONTROLLER,),
        "servo_params": (CONTROLLER,),
    },
    "ask": {
        "command_lease": (CONTROLLER,), "command_takeover": (CONTROLLER,),  # who commands the vehicle
        "camera_info": ANYONE, "robot_info": ANYONE, "sim_world": ANYONE, "servo_status": ANYONE,
        "servo_goal": (TOOLS,), "servo_cancel": (TOOLS,), "servo_params": (TOOLS,),
        "sim_reset": (TOOLS,), "sim_resume": (TOOLS,), "vehicle_command": (TOOLS,),
    },
}
# Liveliness tokens ``alive/<name>`` and ``diag/<name>`` queryables, per role (``commander/*``: the
# controller's bid for the lease). Tools may declare any other name (alive/view, alive/foxglove ...).
TOKENS: dict[str, tuple[str, ...]] = {
    CAMERA: ("camera", "robot"), VEHICLE: ("vehicle", "robot"), DETECTOR: ("detector",),
    CONTROLLER: ("controller",), SUPERVISOR: ("supervisor",), TOOLS: ()}
# zenoh message kinds of each act (ingress, from the acting session)
ACTS = {"put": ["put", "delete"], "serve": ["declare_queryable", "reply"], "ask": ["query"]}

USERS = (*SERVICE_USERS, "ground", "operator", "observer")  # every user of a split deployment
# Each host's folder (made by `ibvs certs`): which users its router accepts, which client files it holds.
HOST_USERS = {"onboard": USERS,
              "ground": ("operator", "observer")}
HOST_CLIENTS = {"onboard": tuple(SERVICE_USERS), "ground": ("ground", "operator", "observer")}

# The link's lease: a cut link is noticed after this long (zenoh's default is 10 s; keep-alives go
# 4 times per lease). Short enough that the ground client reports a lost server in seconds.
LINK_LEASE_MS = 3000
# The ground router's retry towards the onboard link (and every client's towards its router).
LINK_RETRY = {"period_init_ms": 200, "period_max_ms": 2000, "period_increase_factor": 2}

# Samples towards the ground never block the onboard router. Measured (tests/deploy/test_netns.py):
# with a ground subscriber on `ibvs/uav/**` (a recorder, the view) and the link cut, the link's
# queue filled and the router's forwarding waited on it (reliable messages wait up to 5 s for
# room): no camera frame reached the detector for 5 s and the goal in flight ABORTED on board.
# So over the TLS link every put is sent as DROP, and in its own lower-priority queue: the goal
# stream's replies (whose QoS zenoh cannot overwrite; 20 Hz, small) keep a queue of their own that
# does not fill within the link's lease. Loopback sessions on board keep their own QoS.
LINK_NEVER_BLOCKS = {"id": "link-never-blocks", "link_protocols": ["tls"], "messages": ["put", "delete"],
                     "flows": ["egress"], "overwrite": {"congestion_control": "drop", "priority": "data_low"}}

# Key expressions relative to every robot (``ibvs/*``): a fleet shares one ACL.
READ_QUERIES = ("servo/status", "sim/world", "camera/info", "diag/**")  # change nothing
OPERATOR_QUERIES = ("servo/goal", "servo/cancel", "servo/params", "sim/reset")
ALL_MESSAGES = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                "liveliness_token", "liveliness_query", "declare_liveliness_subscriber"]


class SecurityError(ValueError):
    """A missing or unusable secrets folder; the message says which file and what to run."""


def _keys(suffixes: tuple[str, ...]) -> list[str]:
    return [f"ibvs/*/{s}" for s in suffixes]


def key_of(attr: str) -> str:
    """``cmd_vel`` -> ``ibvs/*/cmd_vel``: a key of :class:`schemas.keys.Keys`, for every robot."""
    from schemas.keys import Keys

    k = Keys("R")
    return "ibvs/*/" + getattr(k, attr)[len(k.ns) + 1:]


def service_rules() -> tuple[list[dict], list[dict], list[dict]]:
    """(rules, subjects, policies) of the on-board services' users, from :data:`GRANTS`."""
    rules: list[dict] = [
        # every local session receives what it subscribed or asked for (``**`` does not match the
        # admin space's ``@`` chunks: named on its own), reads every stream and watches liveliness
        {"id": "local-receive", "permission": "allow", "flows": ["egress"], "messages": ALL_MESSAGES,
         "key_exprs": ["**", "@/**"]},
        {"id": "local-read", "permission": "allow", "flows": ["ingress"],
         "messages": ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
         "key_exprs": ["ibvs/**"]},
        {"id": "local-diag", "permission": "allow", "flows": ["ingress"], "messages": ["query"],
         "key_exprs": ["ibvs/*/diag/**"]},
    ]
    policies: list[dict] = [{"id": "local", "rules": ["local-receive", "local-read", "local-diag"],
                             "subjects": list(SERVICE_ROLES)}]
    for role in SERVICE_ROLES:
        ids = []
        for act, table in GRANTS.items():
            keys = sorted(key_of(a) for a, roles in table.items() if role in roles)
            if keys:
                rules.append({"id": f"{role}-{act}", "permission": "allow", "flows": ["ingress"],
                              "messages": ACTS[act], "key_exprs": keys})
                ids.append(f"{role}-{act}")
        names = TOKENS[role]
        if role == CONTROLLER:
            rules.append({"id": f"{role}-token", "permission": "allow", "flows": ["ingress"],
                          "messages": ["liveliness_token"],
                          "key_exprs": ["ibvs/*/commander/*", *(f"ibvs/*/alive/{n}" for n in names)]})
        elif names:
            rules.append({"id": f"{role}-token", "permission": "allow", "flows": ["ingress"],
                          "messages": ["liveliness_token"],
                          "key_exprs": [f"ibvs/*/alive/{n}" for n in names]})
        else:  # tools: their own names, never a service's (deny wins over allow)
            rules.append({"id": f"{role}-token", "permission": "allow", "flows": ["ingress"],
                          "messages": ["liveliness_token"], "key_exprs": ["ibvs/*/alive/*"]})
            rules.append({"id": f"{role}-no-service-token", "permission": "deny", "flows": ["ingress"],
                          "messages": ["liveliness_token", "declare_queryable", "reply"],
                          "key_exprs": sorted({f"ibvs/*/{kind}/{n}" for kind in ("alive", "diag")
                                               for r in SERVICE_ROLES for n in TOKENS[r]})})
            rules.append({"id": f"{role}-diag", "permission": "allow", "flows": ["ingress"],
                          "messages": ["declare_queryable", "reply"], "key_exprs": ["ibvs/*/diag/*"]})
            rules.append({"id": f"{role}-admin", "permission": "allow", "flows": ["ingress"],
                          "messages": ["query"], "key_exprs": ["@/*/router", "@/*/router/**"]})
            ids += [f"{role}-no-service-token", f"{role}-diag", f"{role}-admin"]
        ids.append(f"{role}-token")
        if names:
            rules.append({"id": f"{role}-diag", "permission": "allow", "flows": ["ingress"],
                          "messages": ["declare_queryable", "reply"],
                          "key_exprs": [f"ibvs/*/diag/{n}" for n in names]})
            ids.append(f"{role}-diag")
        policies.append({"id": role, "rules": ids, "subjects": [role]})
    subjects = [{"id": role, "usernames": sorted(u for u, rs in SERVICE_USERS.items() if role in rs)}
                for role in SERVICE_ROLES]
    return rules, subjects, policies


def local_acl() -> dict:
    """zenoh ``access_control`` of a single-host router (plain `ibvs up`): the service users only."""
    rules, subjects, policies = service_rules()
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def _rules() -> list[dict]:
    return [
        {"id": "everything", "permission": "allow", "flows": ["ingress", "egress"],
         "messages": ALL_MESSAGES, "key_exprs": ["**"]},
        # a reader declares subscribers and watches liveliness (server presence)
        {"id": "read-declare", "permission": "allow", "flows": ["ingress"],
         "messages": ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
         "key_exprs": ["ibvs/**"]},
        {"id": "read-query", "permission": "allow", "flows": ["ingress"], "messages": ["query"],
         "key_exprs": _keys(READ_QUERIES)},
        # what flows to a reader: samples, replies, and the declarations that route them
        {"id": "read-receive", "permission": "allow", "flows": ["egress"],
         "messages": ["put", "delete", "reply", "declare_subscriber", "declare_queryable",
                      "liveliness_token"],
         "key_exprs": ["ibvs/**"]},
        {"id": "operate", "permission": "allow", "flows": ["ingress"], "messages": ["query"],
         "key_exprs": _keys(OPERATOR_QUERIES)},
    ]


READER_RULES = ["read-declare", "read-query", "read-receive"]
OPERATOR_RULES = [*READER_RULES, "operate"]


def acl(role: str) -> dict:
    """zenoh ``access_control`` for the router of ``role`` (default deny)."""
    if role == "onboard":  # the services' users (least privilege), plus the ground's
        rules, subjects, policies = service_rules()
        return {"enabled": True, "default_permission": "deny", "rules": rules + _rules()[1:],
                "subjects": subjects + [{"id": "operator", "usernames": ["ground", "operator"]},
                                        {"id": "observer", "usernames": ["observer"]}],
                "policies": policies + [
                    {"id": "operator", "rules": OPERATOR_RULES, "subjects": ["operator"]},
                    {"id": "observer", "rules": READER_RULES, "subjects": ["observer"]}]}
    if role == "ground":
        # The uplink is the ground router's own outgoing TLS session (it listens on TCP only, so no
        # client can arrive over TLS); it brings the onboard traffic in.
        subjects = [{"id": "uplink", "link_protocols": ["tls"]},
                    {"id": "operator", "usernames": ["operator"]},
                    {"id": "observer", "usernames": ["observer"]}]
        full = "uplink"
    else:
        raise SecurityError(f"role {role!r}: expected one of {', '.join(ROLES)}")
    return {"enabled": True, "default_permission": "deny", "rules": _rules(), "subjects": subjects,
            "policies": [{"id": "full", "rules": ["everything"], "subjects": [full]},
                         {"id": "operator", "rules": OPERATOR_RULES, "subjects": ["operator"]},
                         {"id": "observer", "rules": READER_RULES, "subjects": ["observer"]}]}


@dataclass(frozen=True)
class HostSecrets:
    """One host's folder made by ``ibvs certs`` (``DIR/onboard`` or ``DIR/ground``)."""

    role: str
    folder: Path

    @classmethod
    def load(cls, role: str, folder: str | Path) -> HostSecrets:
        if role not in ROLES:
            raise SecurityError(f"role {role!r}: expected one of {', '.join(ROLES)}")
        s = cls(role, Path(folder).resolve())
        need = [s.ca, s.users, *(s.client_file(u) for u in HOST_CLIENTS[role])]
        if role == "onboard":
            need += [s.cert, s.key]
        for p in need:
            if not p.is_file():
                raise SecurityError(f"{p} is missing: make the secrets with `ibvs certs --out DIR "
                                    f"--host <onboard address>` and give --secrets DIR/{role}")
        return s

    ca = property(lambda self: self.folder / "ca.pem")
    cert = property(lambda self: self.folder / "onboard.pem")
    key = property(lambda self: self.folder / "onboard.key")
    users = property(lambda self: self.folder / "users.txt")

    def client_file(self, user: str) -> Path:
        """A zenoh config file carrying ``user``'s credentials (``--zenoh-config`` / ZENOH_CONFIG)."""
        return self.folder / f"{user}.json5"

    def credentials(self, user: str) -> tuple[str, str]:
        data = json.loads(self.client_file(user).read_text())
        a = data["transport"]["auth"]["usrpwd"]
        return a["user"], a["password"]

    def router_overrides(self) -> dict[str, object]:
        """zenoh config entries (key -> JSON value) for this host's router."""
        if self.role == "onboard":
            tls = {"listen_certificate": str(self.cert), "listen_private_key": str(self.key),
                   "root_ca_certificate": str(self.ca)}
        else:
            tls = {"root_ca_certificate": str(self.ca), "verify_name_on_connect": True}
        auth: dict[str, str] = {"dictionary_file": str(self.users)}
        if self.role == "ground":  # it logs in to the onboard link; the onboard router logs in nowhere
            auth["user"], auth["password"] = self.credentials("ground")
        out: dict[str, object] = {
            "transport/auth/usrpwd": auth,
            "transport/link/tls": tls,
            "transport/link/tx/lease": LINK_LEASE_MS,
            "access_control": acl(self.role),
        }
        if self.role == "onboard":
            out["qos"] = {"network": [LINK_NEVER_BLOCKS]}
        return out


def client_config_text(user: str, password: str) -> str:
    """The content of a ``<user>.json5`` client file (credentials only: endpoints come from
    ``--endpoint`` / IBVS_ENDPOINT as usual)."""
    return json.dumps({"transport": {"auth": {"usrpwd": {"user": user, "password": password}}}},
                      indent=2) + "\n"
