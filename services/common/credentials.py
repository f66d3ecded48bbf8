"""The credentials of one run of a closed bus (plain ``ibvs up``, every :class:`Stack`), and how the
same user's tools find them with no flags.

A run gets a folder of its own under :func:`runtime_root` (``$XDG_RUNTIME_DIR/ibvs``, else
``~/.config/ibvs``; mode 0700, so another user of the machine cannot even list it)::

    run-XXXXXXXX/users.txt          the router's user:password dictionary (0600)
    run-XXXXXXXX/<user>.json5       one client file per service user (0600), see
                                    services.common.security.SERVICE_USERS
    run-XXXXXXXX/owner              the pid (and start time) of the process that removes the run
                                    when it ends (``ibvs up``, a :class:`Stack`)
    tcp-127.0.0.1-7447 -> run-XXXXXXXX     a link named after the router's endpoint, made once
                                    its port is known: a client of that endpoint finds tools.json5

A run whose owner was killed (SIGKILL, a crash) leaves its folder and link behind. A later plain
router that gets the same port would then see this user's tools log in as ``tools``, and zenoh
refuses a client with credentials on a router without them (its handshake times out): so a run
whose owner is gone is stale, and :func:`find_run` ignores it and removes its folder. A ``run-*``
folder that names no owner (made by a version before the owner file) is ignored too; compose's
folder (``compose-*``, made by a one-shot container) names none and is kept.

:func:`find_run` only meets the run of the endpoint it looks up, and most runs are on a port
that no later run gets (``tcp/127.0.0.1:0``, every test's and bench's stack): their folders, the
passwords in them, would pile up. So every new run first removes the stale runs of the folder and
the links that lead nowhere (:func:`remove_stale_runs`).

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
RUN_PREFIX = "run-"  # a process's run (compose's folder is named after its endpoint)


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
        remove_stale_runs(root)
        if name is None:
            folder = Path(tempfile.mkdtemp(prefix=RUN_PREFIX, dir=root))  # 0700 by mkdtemp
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

    def publish(self, endpoint: str, owner_pid: int | None = None) -> Path:
        """Name this run after the router's endpoint, so that tools of that endpoint find it (a
        stale link left by a run that was killed is replaced). ``owner_pid``: the process that
        removes the run; once it is gone the run is stale. None: kept until removed (compose's,
        made by a one-shot container)."""
        if owner_pid is not None:
            _write_private(self.folder / "owner", f"{owner_pid} {_start_time(owner_pid) or ''}\n")
        link = self.folder.parent / endpoint_slug(endpoint)
        tmp = self.folder.parent / f".{link.name}.{os.getpid()}"
        tmp.unlink(missing_ok=True)
        tmp.symlink_to(self.folder.name)
        os.replace(tmp, link)  # atomic: a tool never sees no link while a run is up
        self.link = link
        return link

    def owner(self) -> tuple[int, str] | None:
        """(pid, start time) of the process the run names as its owner, or None when it names none
        (compose's run, an older version's, or not ours to read)."""
        try:
            pid_text, _, start = (self.folder / "owner").read_text().strip().partition(" ")
            return int(pid_text), start
        except (OSError, ValueError):
            return None

    def remove(self) -> None:
        if self.link is not None:
            try:
                if os.readlink(self.link) == self.folder.name:  # not a newer run's link
                    self.link.unlink()
            except OSError:
                pass
            self.link = None
        shutil.rmtree(self.folder, ignore_errors=True)


def _alive(pid: int, start: str) -> bool:
    """Whether process ``pid`` runs and is the one that started at ``start`` (not a later process
    given the same pid; an empty ``start`` is not checked)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # a process of another user holds that pid now: checked by its start time
    now = _start_time(pid)
    return not start or now is None or now == start


def _start_time(pid: int) -> str | None:
    """When process ``pid`` started (Linux: field 22 of /proc/PID/stat, clock ticks since boot),
    to tell it from a later process given the same pid; None where that cannot be read."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat.rpartition(")")[2].split()  # the command name, in parentheses, may hold spaces
    return fields[19] if len(fields) > 19 else None


def remove_stale_runs(root: Path | None = None) -> list[Path]:
    """Remove the ``run-*`` folders whose owner has ended (killed: its own cleanup never ran), then
    the links to folders that are gone. Kept: live runs, compose's folders and a run that names no
    owner yet (:meth:`RunCredentials.make` writes the folder before :meth:`~RunCredentials.publish`
    names its owner: another process's run may be between the two). Returns what was removed."""
    root = root or runtime_root()
    removed: list[Path] = []
    try:
        entries = sorted(root.iterdir())
    except OSError:
        return removed
    for path in entries:
        if path.name.startswith(RUN_PREFIX) and not path.is_symlink() and path.is_dir():
            owner = RunCredentials(path).owner()
            if owner is not None and not _alive(*owner):
                shutil.rmtree(path, ignore_errors=True)
                removed.append(path)
    for path in entries:
        if path.is_symlink() and not path.name.startswith(".") and not path.exists() \
                and _drop_dangling_link(path):
            removed.append(path)
    return removed


def _drop_dangling_link(link: Path) -> bool:
    """Unlink ``link`` if it still leads nowhere. Another run may :meth:`~RunCredentials.publish`
    a live link of that name at any moment: the link is first moved aside (atomic, so what is moved
    is whatever was there), and one that turns out to lead somewhere is put back unless a newer
    one took its place (``os.link`` never overwrites)."""
    aside = link.parent / f".{link.name}.sweep.{os.getpid()}"
    try:
        os.replace(link, aside)
    except OSError:
        return False
    if not aside.exists():  # still dangling: it was the stale one
        aside.unlink(missing_ok=True)
        return True
    try:
        os.link(aside, link, follow_symlinks=False)
    except FileExistsError:
        pass  # a newer run's link is there now
    except OSError:
        os.replace(aside, link)
        return False
    aside.unlink(missing_ok=True)
    return False


def find_run(endpoint: str, root: Path | None = None) -> RunCredentials | None:
    """The run whose router listens on ``endpoint``, when this user can read it and its owner
    still runs (a stale run's folder is removed; its link then dangles until the next run on that
    endpoint replaces it)."""
    link = (root or runtime_root()) / endpoint_slug(endpoint)
    try:
        folder = link.resolve(strict=True)
        if not (folder / "users.txt").is_file():
            return None
    except (OSError, RuntimeError):  # absent, or a folder this user may not enter
        return None
    run = RunCredentials(folder)
    owner = run.owner()
    if owner is None:  # compose's run names none; a process's run that names none is an older
        return None if folder.name.startswith(RUN_PREFIX) else run  # version's: owner unknown
    if not _alive(*owner):
        shutil.rmtree(folder, ignore_errors=True)  # only that dead run's: a newer run has its own
        return None
    return run


def find_client_file(endpoint: str, user: str = TOOLS, root: Path | None = None) -> Path | None:
    """``user``'s client file of the run on ``endpoint`` when this process may read it, else None."""
    run = find_run(endpoint, root)
    if run is None:
        return None
    path = run.client_file(user)
    return path if os.access(path, os.R_OK) else None
