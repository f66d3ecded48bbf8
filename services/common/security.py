"""Who may do what on a split deployment (onboard + ground), and the zenoh settings that enforce it.

Two hosts, two routers (see docs/deploy.md):

- **onboard**: the control loop (sim or driver, detector, controller) on a loopback TCP endpoint,
  plus a TLS listener (the "link") for the ground. Its router checks user/password on every
  session (``transport/auth/usrpwd``) and applies :func:`acl` for role ``onboard``.
- **ground**: a router that connects to the onboard link over TLS (user ``ground``), and listens on
  loopback TCP for the operator's tools (users ``operator`` and ``observer``).

Users (one dictionary file per router, ``user:password`` lines, made by :mod:`services.common.certs`):

- ``onboard``: the on-board services; everything.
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
USERS = ("onboard", "ground", "operator", "observer")
# Each host's folder (made by `ibvs certs`): which users its router accepts, which client files it holds.
HOST_USERS = {"onboard": ("onboard", "ground", "operator", "observer"), "ground": ("operator", "observer")}
HOST_CLIENTS = {"onboard": ("onboard",), "ground": ("ground", "operator", "observer")}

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
    if role == "onboard":
        subjects = [{"id": "onboard", "usernames": ["onboard"]},
                    {"id": "operator", "usernames": ["ground", "operator"]},
                    {"id": "observer", "usernames": ["observer"]}]
        full = "onboard"
    elif role == "ground":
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
            user, password = self.credentials("onboard")
            tls = {"listen_certificate": str(self.cert), "listen_private_key": str(self.key),
                   "root_ca_certificate": str(self.ca)}
        else:
            user, password = self.credentials("ground")
            tls = {"root_ca_certificate": str(self.ca), "verify_name_on_connect": True}
        out: dict[str, object] = {
            "transport/auth/usrpwd": {"user": user, "password": password,
                                      "dictionary_file": str(self.users)},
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
