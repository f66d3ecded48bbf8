"""The credentials of a ``docker compose up`` (docker-compose.yml's one-shot ``credentials``
service, docs/docker.md "Closed by default"): the run folder of :class:`RunCredentials`, laid out
so that each container can read its own file only.

The host user's :func:`~services.common.credentials.runtime_root` is bind-mounted into the
``credentials`` container (the variables ``XDG_RUNTIME_DIR`` / ``HOME`` mapped, so that the same
function finds the same folder); it makes, once, ::

    <runtime root>/compose-tcp-127.0.0.1-<port>/     host user, 0711: every uid may open a file by
                                                      name, nobody but the host user may list it
        users.txt        router uid          0400    the router's user:password dictionary
        robot.json5      sim uid             0400    the sim (camera + vehicle)
        detector.json5   detector uid        0400
        controller.json5 controller uid      0400
        tools.json5      host user, tools gid 0640   the host's `ibvs` and the `task` container
        camera.json5 ... host user           0600    the other service users (not run by compose)
    <runtime root>/tcp-127.0.0.1-<port> -> compose-...   the link `ibvs` on the host follows

Each service container bind-mounts that folder read-only on /secrets and runs under its own uid
(:data:`COMPOSE_UIDS`), so a compromised detector container cannot read the controller's file.
Kept across runs (a ``docker compose run`` or a second ``up`` re-runs the service while the router
holds the old dictionary): remove the folder to rotate. ``insecure``: the old open bus, service
files with no credentials (a client with credentials cannot join an open zenoh router).
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from collections.abc import Mapping
from pathlib import Path

from services.common.credentials import RunCredentials, endpoint_slug
from services.common.security import SERVICE_USERS, TOOLS

log = logging.getLogger("ibvs.credentials")

# The uid (and gid) each container runs under, and whose file it reads. High numbers, far from a
# distribution's users (1000+) and system users (<1000): a container's uid is a host uid, and a
# host user with one of these uids could read that file (docs/docker.md says so).
ROUTER = "router"
COMPOSE_UIDS: dict[str, int] = {ROUTER: 61000, "robot": 61001, "detector": 61002, "controller": 61003,
                                TOOLS: 61004}
# the service users whose file a container reads (the router reads users.txt)
CONTAINER_USERS = tuple(u for u in COMPOSE_UIDS if u != ROUTER)


def folder_name(endpoint: str) -> str:
    """``tcp/127.0.0.1:7447`` -> ``compose-tcp-127.0.0.1-7447`` (docker-compose.yml mounts it)."""
    return "compose-" + endpoint_slug(endpoint)


def _complete(run: RunCredentials) -> bool:
    """Every service user in the dictionary, and each client file carrying the dictionary's
    password (not an insecure run's, nor a half-written one)."""
    try:
        pairs = dict(line.split(":", 1) for line in run.users.read_text().splitlines() if line)
        if set(pairs) != set(SERVICE_USERS):
            return False
        for user, pw in pairs.items():
            auth = json.loads(run.client_file(user).read_text())["transport"]["auth"]["usrpwd"]
            if (auth["user"], auth["password"]) != (user, pw):
                return False
    except (OSError, ValueError, KeyError, TypeError):
        return False
    return True


def _mkdirs_owned(path: Path, top: Path, owner: tuple[int, int]) -> None:
    """``path`` and the folders between ``top`` and it, owned by ``owner``: the missing ones made,
    root-owned ones given back (Docker makes a missing bind source and its parents root-owned)."""
    chain = []
    p = path
    while p != top:
        if p == p.parent:
            raise ValueError(f"{path} is not below {top}")
        chain.append(p)
        p = p.parent
    for d in reversed(chain):
        if not d.exists():
            d.mkdir(mode=0o700)
            os.chown(d, *owner)
        elif d.stat().st_uid == 0 and owner[0] != 0:
            os.chown(d, *owner)


def _own(path: Path, uid: int, gid: int, mode: int) -> None:
    os.chmod(path, mode)  # before chown: then only the owner (or CAP_FOWNER) may
    os.chown(path, uid, gid)


def compose_credentials(root: Path, endpoint: str, top: Path, *, insecure: bool = False,
                        uids: Mapping[str, int] = COMPOSE_UIDS) -> Path:
    """Make (or keep) the compose run's folder under ``root`` (the host user's runtime root,
    below ``top``, the bind-mounted host folder whose owner is the host user) and link it as
    ``endpoint``'s run. Returns the folder."""
    st = top.stat()
    host = (st.st_uid, st.st_gid)
    _mkdirs_owned(root, top, host)
    _own(root, *host, 0o700)
    folder = root / folder_name(endpoint)
    run = RunCredentials(folder)
    link = root / endpoint_slug(endpoint)
    if insecure:
        if link.is_symlink() and os.readlink(link) == folder.name:
            link.unlink()  # the host's tools connect with nothing, as to any open router
        shutil.rmtree(folder, ignore_errors=True)
        folder.mkdir(mode=0o700)
        for user in SERVICE_USERS:
            (folder / f"{user}.json5").write_text("{}\n")  # a zenoh config with no credentials
        log.warning("IBVS_INSECURE: no credentials made: the bus is open to every local user and process")
    elif _complete(run):
        log.info("credentials kept: %s (remove it to rotate them)", folder)
    else:
        shutil.rmtree(folder, ignore_errors=True)
        run = RunCredentials.make(root, folder.name)
        log.info("credentials made: %s", folder)
    # each container its own file; the host user the folder and the tools file (group: the task
    # container's gid, so that `docker compose run --rm task` reads it too)
    _own(folder, *host, 0o711)
    for user in SERVICE_USERS:
        path = run.client_file(user)
        if user == TOOLS:
            _own(path, host[0], uids[TOOLS], 0o640)
        elif user in uids:
            _own(path, uids[user], uids[user], 0o400)
        else:
            _own(path, *host, 0o600)
    if not insecure:
        _own(run.users, uids[ROUTER], uids[ROUTER], 0o400)
        link = run.publish(endpoint)
        os.chown(link, *host, follow_symlinks=False)
        log.info("host tools of uid %d on %s log in as %s (%s)", host[0], endpoint, TOOLS, link)
    return folder
