"""Zenoh user/password authentication (``transport.auth.usrpwd``) for runs across hosts.

Credentials never go on a command line (``ps`` shows those to every user of the machine). They come
from, in this order:

- ``FORMATION_COSIM_ZENOH_CREDENTIALS=FILE`` (what ``--credentials FILE`` sets for the process and
  the agents it starts): a file only its owner can read (``chmod 600``) in Zenoh's dictionary
  format, one ``user:password`` a line. A router takes the whole file as its dictionary of the
  users it admits; a client (agent, host, orchestrator connecting to a router) takes the one line
  it must hold.
- ``FORMATION_COSIM_ZENOH_USER`` and ``FORMATION_COSIM_ZENOH_PASSWORD``: a client's user and
  password; a router started with them admits that one user.

Without any of these, sessions are opened without authentication, as before. A router that has a
dictionary refuses, at connect, every client without a valid user and password (Zenoh closes the
transport during its handshake: ``zenoh.open`` raises).
"""

from __future__ import annotations

import atexit
import json
import os
import shutil
import stat
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

from .errors import AgentError

ENV_FILE = "FORMATION_COSIM_ZENOH_CREDENTIALS"
ENV_USER = "FORMATION_COSIM_ZENOH_USER"
ENV_PASSWORD = "FORMATION_COSIM_ZENOH_PASSWORD"


class CredentialsError(AgentError):
    """A credentials file or variable is unusable (unsafe permissions, wrong format, missing)."""


@dataclass(frozen=True)
class Credentials:
    """One user and password, and where they came from (for messages; never the password)."""

    user: str
    password: str = field(repr=False)
    source: str = ""


def check_private(path: str | os.PathLike) -> Path:
    """``path`` as an absolute `Path`, if it is a regular file that only its owner may read or
    write; otherwise `CredentialsError` naming what is wrong."""
    p = Path(path).expanduser()
    try:
        st = p.stat()
    except OSError as exc:
        raise CredentialsError(f"credentials file {p}: cannot read it ({exc.strerror}); expected a "
                               f"file of user:password lines") from None
    if not stat.S_ISREG(st.st_mode):
        raise CredentialsError(f"credentials file {p}: is not a regular file; expected a file of "
                               f"user:password lines")
    mode = stat.S_IMODE(st.st_mode)
    if mode & 0o077:
        who = " and ".join(w for w, bits in (("its group", 0o070), ("others", 0o007)) if mode & bits)
        raise CredentialsError(f"credentials file {p}: mode {mode:04o} gives {who} access to it; "
                               f"expected a file only its owner can read (chmod 600 {p})")
    return p.resolve()


def read_dictionary(path: str | os.PathLike) -> list[Credentials]:
    """The entries of a credentials file, parsed as Zenoh parses a dictionary file: one
    ``user:password`` a line (split at the first ``:``, both trimmed and non-empty), blank lines
    skipped. The file must pass `check_private`."""
    p = check_private(path)
    try:
        text = p.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise CredentialsError(f"credentials file {p}: cannot read it ({exc}); expected a file of "
                               f"user:password lines") from None
    out: list[Credentials] = []
    for n, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line:
            continue
        user, sep, password = line.partition(":")
        if not sep or not user.strip() or not password.strip():
            raise CredentialsError(f"credentials file {p}, line {n}: expected user:password (both "
                                   f"non-empty)")
        out.append(Credentials(user.strip(), password.strip(), f"file {p}"))
    if not out:
        raise CredentialsError(f"credentials file {p}: is empty; expected user:password lines")
    return out


def read_file(path: str | os.PathLike) -> Credentials:
    """The one user and password of a client's credentials file."""
    entries = read_dictionary(path)
    if len(entries) != 1:
        raise CredentialsError(f"credentials file {check_private(path)}: has {len(entries)} "
                               f"user:password lines; a client needs exactly one")
    return entries[0]


def from_env(environ: Mapping[str, str] | None = None) -> Credentials | None:
    """The client credentials the environment gives (see the module's docstring), or None."""
    env = os.environ if environ is None else environ
    path = env.get(ENV_FILE)
    if path:
        return read_file(path)
    user, password = env.get(ENV_USER), env.get(ENV_PASSWORD)
    if user is None and password is None:
        return None
    if not user or not password or ":" in user:
        raise CredentialsError(f"{ENV_USER} and {ENV_PASSWORD}: expected both set, non-empty, and "
                               f"no ':' in the user; got "
                               f"{'a user' if user else 'no user'} and "
                               f"{'a password' if password else 'no password'}")
    return Credentials(user.strip(), password.strip(), f"{ENV_USER}/{ENV_PASSWORD}")


def configured(environ: Mapping[str, str] | None = None) -> str | None:
    """Where this process's credentials come from ("file X", "FORMATION_COSIM_ZENOH_USER/..."),
    or None when none are configured. Raises `CredentialsError` if they are unusable."""
    env = os.environ if environ is None else environ
    if env.get(ENV_FILE):
        return f"file {check_private(env[ENV_FILE])}"
    c = from_env(env)
    return None if c is None else c.source


_generated: list[str] = []


def _env_dictionary(c: Credentials) -> str:
    """A router's dictionary holding the one user of the environment: a file of this process's
    private temporary directory, removed when the process exits (Zenoh reads it at open)."""
    d = tempfile.mkdtemp(prefix="formation-cosim-zenoh-")   # mode 0700
    if not _generated:
        atexit.register(lambda: [shutil.rmtree(x, ignore_errors=True) for x in _generated])
    _generated.append(d)
    path = os.path.join(d, "users")
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(f"{c.user}:{c.password}\n")
    return path


def apply(conf, environ: Mapping[str, str] | None = None) -> str | None:
    """Put the environment's credentials into the `zenoh.Config` ``conf``: a router gets its
    dictionary (``transport/auth/usrpwd/dictionary_file``; one its configuration names already is
    kept, and checked as a credentials file), a client or peer its ``user`` and ``password``.
    Returns where they came from, or None (``conf`` unchanged)."""
    env = os.environ if environ is None else environ
    mode = json.loads(conf.get_json("mode"))
    if mode == "router":
        given = json.loads(conf.get_json("transport/auth/usrpwd/dictionary_file"))
        if given:
            read_dictionary(given)
            return f"file {Path(given).resolve()}"
        if env.get(ENV_FILE):
            path = check_private(env[ENV_FILE])
            read_dictionary(path)
            conf.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(path)))
            return f"file {path}"
        c = from_env(env)
        if c is None:
            return None
        conf.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(_env_dictionary(c)))
        return c.source
    c = from_env(env)
    if c is None:
        return None
    conf.insert_json5("transport/auth/usrpwd/user", json.dumps(c.user))
    conf.insert_json5("transport/auth/usrpwd/password", json.dumps(c.password))
    return c.source
