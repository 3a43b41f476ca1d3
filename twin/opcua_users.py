"""OPC UA users of the stand-in's server: a TOML file of salted password hashes with roles.

File format (``--users FILE``), one table per user::

    [users."alice"]
    role = "operator"                       # "reader" | "operator"
    hash = "scrypt$16384$8$1$<salt b64>$<key b64>"

The hash is :func:`hashlib.scrypt` (n = 2^14, r = 8, p = 1, 16-byte random salt, 32-byte
key), compared in constant time (:func:`hmac.compare_digest`); the password itself is
never stored. Roles: ``reader`` may browse, read and subscribe; ``operator`` may also
call ``ApplyGains``. Nobody may write a variable (:class:`RoleRuleset`). Unknown names,
wrong passwords and anonymous sessions get no user (the session is refused): this
replaces asyncua's permissive default user manager, which lets everyone in.

This module needs no asyncua for the file (``servotwin opcua-user``); the asyncua parts
(:func:`user_manager`, :func:`role_ruleset`) import it when called.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import os
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

from twin.errors import ParameterError

ROLES = ("reader", "operator")
NAME_RE = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")
SCRYPT_N, SCRYPT_R, SCRYPT_P, KEY_LEN = 2**14, 8, 1, 32


@dataclass(frozen=True)
class UserEntry:
    """One user of the users file: name, role (``reader``/``operator``), scrypt hash string."""

    name: str
    role: str
    hash: str


def hash_password(password: str, *, salt: bytes | None = None) -> str:
    """The ``scrypt$n$r$p$salt$key`` string of ``password`` (new random salt unless given)."""
    salt = os.urandom(16) if salt is None else salt
    key = hashlib.scrypt(password.encode(), salt=salt, n=SCRYPT_N, r=SCRYPT_R, p=SCRYPT_P, dklen=KEY_LEN)
    b64 = lambda b: base64.b64encode(b).decode()  # noqa: E731
    return f"scrypt${SCRYPT_N}${SCRYPT_R}${SCRYPT_P}${b64(salt)}${b64(key)}"


def verify_password(password: str, stored: str) -> bool:
    """True if ``password`` matches the ``scrypt$...`` string ``stored`` (constant-time compare)."""
    try:
        algo, n, r, p, salt, key = stored.split("$")
        if algo != "scrypt":
            return False
        want = base64.b64decode(key)
        got = hashlib.scrypt(password.encode(), salt=base64.b64decode(salt), n=int(n), r=int(r), p=int(p),
                             dklen=len(want))
    except (ValueError, TypeError):
        return False
    return hmac.compare_digest(got, want)


def check_name(name: str) -> str:
    """``name`` if it is a valid user name (letters, digits, ``_.-``, 1..64), else ParameterError."""
    if not NAME_RE.match(name or ""):
        raise ParameterError(f"user name {name!r} must be 1-64 letters, digits, '_', '.' or '-'")
    return name


def read_users(path: Path) -> dict[str, UserEntry]:
    """Read a users file. Raises ParameterError naming the file and the bad entry."""
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ParameterError(f"users file {path} does not exist; create it with "
                             "'servotwin opcua-user add FILE NAME --role operator'") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ParameterError(f"users file {path} cannot be read as TOML: {exc}") from None
    users = {}
    for name, entry in (doc.get("users") or {}).items():
        if not isinstance(entry, dict) or entry.get("role") not in ROLES or not str(entry.get("hash", "")).startswith(
                "scrypt$") or not NAME_RE.match(name):
            raise ParameterError(f"users file {path}: user {name!r} needs role = one of {', '.join(ROLES)} and "
                                 "hash = \"scrypt$...\" (write entries with 'servotwin opcua-user add')")
        users[name] = UserEntry(name, entry["role"], entry["hash"])
    return users


def format_users(users: dict[str, UserEntry]) -> str:
    """The TOML text of ``users`` (names and hashes contain no characters that need escaping)."""
    lines = ["# servotwin OPC UA users: scrypt password hashes and roles (reader | operator).",
             "# Written by 'servotwin opcua-user add'; the passwords are not stored.", ""]
    for u in users.values():
        lines += [f'[users."{u.name}"]', f'role = "{u.role}"', f'hash = "{u.hash}"', ""]
    return "\n".join(lines)


def authenticate(users: dict[str, UserEntry], name: str | None, password: str | None) -> UserEntry | None:
    """The entry of ``name`` if ``password`` is right, else None (also for unknown names)."""
    entry = users.get(name or "")
    if entry is None or password is None:
        return None
    return entry if verify_password(password, entry.hash) else None


# ----------------------------------------------------------------------------- asyncua side
def _role_user(name: str, role: str):
    """An asyncua ``User`` (role User) carrying the servotwin role as ``st_role``."""
    from asyncua.crypto.permission_rules import User, UserRole

    user = User(role=UserRole.User, name=name)
    user.st_role = role
    return user


def user_manager(users: dict[str, UserEntry]):
    """An asyncua user manager over ``users``: a user with ``st_role`` for a right name +
    password, None (session refused) otherwise (anonymous sessions included)."""
    from asyncua.server.user_managers import UserManager

    class FileUserManager(UserManager):
        def get_user(self, iserver, username=None, password=None, certificate=None):
            entry = authenticate(users, username, password)
            return None if entry is None else _role_user(entry.name, entry.role)

    return FileUserManager()


def anonymous_reader_manager():
    """The user manager of a server without ``--users``: every session is a reader (read-only server)."""
    from asyncua.server.user_managers import UserManager

    class ReaderManager(UserManager):
        def get_user(self, iserver, username=None, password=None, certificate=None):
            return _role_user(username or "anonymous", "reader")

    return ReaderManager()


def role_ruleset():
    """asyncua permission ruleset: readers browse / read / subscribe; operators may also Call;
    nobody writes, adds or deletes nodes."""
    from asyncua import ua
    from asyncua.crypto.permission_rules import USER_TYPES, PermissionRuleset

    call = ua.NodeId(ua.ObjectIds.CallRequest_Encoding_DefaultBinary)
    never = {ua.NodeId(ua.ObjectIds.WriteRequest_Encoding_DefaultBinary), call}
    reader = {ua.NodeId(t) for t in USER_TYPES} - never
    allowed = {"reader": reader, "operator": reader | {call}}

    class RoleRuleset(PermissionRuleset):
        def check_validity(self, user, action_type_id, body):
            return action_type_id in allowed.get(getattr(user, "st_role", None), set())

    return RoleRuleset()


__all__ = ["ROLES", "UserEntry", "hash_password", "verify_password", "read_users", "format_users",
           "authenticate", "check_name", "user_manager", "anonymous_reader_manager", "role_ruleset"]
