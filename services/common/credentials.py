"""The credentials of one run of a closed bus (plain ``ibvs up``, every :class:`Stack`), and how the
same user's tools find them with no flags.

A run gets a folder of its own under :func:`runtime_root` (``$XDG_RUNTIME_DIR/ibvs``, else
``~/.config/ibvs``; mode 0700, so another user of the machine cannot even list it)::

    run-XXXXXXXX/users.txt          the router's user:password dictionary (0600)
    run-XXXXXXXX/<user>.json5       one client file per service user (0600), see
                                    services.common.security.SERVICE_USERS
    tcp-127.0.0.1-7447 -> run-XXXXXXXX     a link named after the router's endpoint, made once
                                    its port is known: a client of that endpoint finds tools.json5

:func:`find_client_file` is what :func:`services.common.bus.make_config` calls when no config file
is given: a tool of the same user connects as ``tools`` (it reads everything, sends goals); a
process that cannot read the file (another user) connects with no credentials and is refused.
"""

from __future__ import annotations

import os
import re
import secrets
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

from services.common.security import SERVICE_USERS, TOOLS, client_config_text

ENV_RUNTIME = "XDG_RUNTIME_DIR"


def runtime_root() -> Path:
    """``$XDG_RUNTIME_DIR/ibvs`` (a per-user tmpfs on systemd hosts), else ``~/.config/ibvs``."""
    base = os.environ.get(ENV_RUNTIME)
    return Path(base) / "ibvs" if base else Path.home() / ".config" / "ibvs"


def endpoint_slug(endpoint: str) -> str:
    """``tcp/127.0.0.1:7447`` -> ``tcp-127.0.0.1-7447`` (a file name)."""
    return re.sub(r"[^A-Za-z0-9._]+", "-", endpoint).strip("-")


def _private_dir(path: Path) -> Path:
    path.mkdir(parents=True, exist_ok=True, mode=0o700)
    os.chmod(path, 0o700)  # mkdir's mode is masked by the umask, and an old folder may be wider
    return path


def _write_private(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(path, 0o600)


@dataclass
class RunCredentials:
    """One run's folder: :meth:`make`, :meth:`publish` once the router listens, :meth:`remove`."""

    folder: Path
    link: Path | None = None

    @classmethod
    def make(cls, root: Path | None = None, name: str | None = None) -> RunCredentials:
        """A new folder (``run-XXXXXXXX``, or ``name``: it must not exist yet) with a random
        password (24 URL-safe characters) per service user."""
        root = _private_dir(root or runtime_root())
        if name is None:
            folder = Path(tempfile.mkdtemp(prefix="run-", dir=root))  # 0700 by mkdtemp
        else:
            folder = root / name
            folder.mkdir(mode=0o700)  # FileExistsError: never mixed with an older run's files
        passwords = {u: secrets.token_urlsafe(18) for u in SERVICE_USERS}
        _write_private(folder / "users.txt", "".join(f"{u}:{p}\n" for u, p in passwords.items()))
        for user, pw in passwords.items():
            _write_private(folder / f"{user}.json5", client_config_text(user, pw))
        return cls(folder)

    @property
    def users(self) -> Path:
        return self.folder / "users.txt"

    def client_file(self, user: str) -> Path:
        if user not in SERVICE_USERS:
            raise KeyError(f"no credential for {user!r}: expected one of {', '.join(SERVICE_USERS)}")
        return self.folder / f"{user}.json5"

    def publish(self, endpoint: str) -> Path:
        """Name this run after the router's endpoint, so that tools of that endpoint find it (a
        stale link left by a run that was killed is replaced)."""
        link = self.folder.parent / endpoint_slug(endpoint)
        tmp = self.folder.parent / f".{link.name}.{os.getpid()}"
        tmp.unlink(missing_ok=True)
        tmp.symlink_to(self.folder.name)
        os.replace(tmp, link)  # atomic: a tool never sees no link while a run is up
        self.link = link
        return link

    def remove(self) -> None:
        if self.link is not None:
            try:
                if os.readlink(self.link) == self.folder.name:  # not a newer run's link
                    self.link.unlink()
            except OSError:
                pass
            self.link = None
        shutil.rmtree(self.folder, ignore_errors=True)


def find_run(endpoint: str, root: Path | None = None) -> RunCredentials | None:
    """The run whose router listens on ``endpoint``, when this user can read it."""
    link = (root or runtime_root()) / endpoint_slug(endpoint)
    try:
        folder = link.resolve(strict=True)
        if not (folder / "users.txt").is_file():
            return None
    except (OSError, RuntimeError):  # absent, or a folder this user may not enter
        return None
    return RunCredentials(folder)


def find_client_file(endpoint: str, user: str = TOOLS, root: Path | None = None) -> Path | None:
    """``user``'s client file of the run on ``endpoint`` when this process may read it, else None."""
    run = find_run(endpoint, root)
    if run is None:
        return None
    path = run.client_file(user)
    return path if os.access(path, os.R_OK) else None
