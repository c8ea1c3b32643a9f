"""Broker credentials for the demo, the compose stack, the latency bench and the tests.

:func:`write_credentials` makes a random password per user, writes each to
``DIR/<user>.password`` (what ``--mqtt-password-file`` reads) and the hashed Mosquitto
password file ``DIR/passwd`` (with ``mosquitto_passwd``), plus the ACL ``DIR/acl``
(:data:`ACL`, the same text as the shipped ``config/mosquitto.acl``): every
authenticated user may publish only its own fix topic ``gcs-tracker/targets/<user>/fix``
(and its OwnTracks topics); only ``tracker`` reads the fixes and publishes the status and
events, which everyone may read; ``replay`` (the scenario replayer, many targets on one
connection) may publish every target's fix topic.

``python -m gcs_tracker.tools.broker_auth --out DIR`` writes them for the compose stack
(``DIR`` is ``secrets/mqtt``, ignored by git; the files are made readable by the
containers' users, so keep the directory private).
"""

from __future__ import annotations

import os
import pwd
import secrets
import shutil
import subprocess
import sys
from pathlib import Path

from gcs_tracker.errors import ToolError
from gcs_tracker.flags import add_flags, parser

USERS = ("tracker", "replay")

ACL = """\
# gcs-tracker's broker ACL (mosquitto acl_file). Anonymous clients are refused by the
# listener (allow_anonymous false); each authenticated client gets:
#   a target (username = its target id): publish its own fix topic only
pattern write gcs-tracker/targets/%u/fix
pattern write owntracks/%u/+
#   everyone: read what the tracker publishes
pattern read gcs-tracker/status
pattern read gcs-tracker/events

# the tracker: reads every fix, alone publishes its status and events
user tracker
topic read gcs-tracker/targets/+/fix
topic read owntracks/+/+
topic write gcs-tracker/status
topic write gcs-tracker/events

# the scenario replayer (many simulated targets on one connection)
user replay
topic write gcs-tracker/targets/+/fix
"""

PASSWD_CANDIDATES = ("/usr/bin/mosquitto_passwd", "/usr/local/bin/mosquitto_passwd")


def mosquitto_passwd_binary() -> str:
    """``mosquitto_passwd`` (Debian's path first); ToolError when it is not installed."""
    for path in PASSWD_CANDIDATES:
        if os.access(path, os.X_OK):
            return path
    found = shutil.which("mosquitto_passwd")
    if found is None:
        raise ToolError("mosquitto_passwd is not installed (apt-get install mosquitto)")
    return found


def write_credentials(
    out: Path, users: tuple[str, ...] = USERS, *, shared: bool = False, mosquitto: bool = True
) -> dict[str, Path]:
    """A fresh password per user in ``out``; returns each user's password file.

    ``shared``: make the files readable by other users (the containers' own users read
    the bind-mounted files); otherwise they are the owner's alone (0600). ``mosquitto``
    False: no hashed ``passwd`` (the embedded broker reads the password files).
    """
    out.mkdir(parents=True, exist_ok=True)
    mode = 0o644 if shared else 0o600
    binary = mosquitto_passwd_binary() if mosquitto else None
    passwd = out / "passwd"
    passwd.unlink(missing_ok=True)
    passwd.touch(mode=0o600)
    files: dict[str, Path] = {}
    for user in users:
        password = secrets.token_urlsafe(24)
        path = out / f"{user}.password"
        path.unlink(missing_ok=True)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(password + "\n")
        files[user] = path
        if binary is None:
            continue
        proc = subprocess.run(
            [binary, "-b", str(passwd), user, password], capture_output=True, text=True, timeout=30
        )
        if proc.returncode != 0:
            raise ToolError(f"mosquitto_passwd failed for {user}: {proc.stderr.strip()}")
    passwd.chmod(mode)
    acl = out / "acl"
    acl.write_text(ACL, encoding="utf-8")
    acl.chmod(mode)
    return files


def broker_conf(port: int, out: Path, host: str = "127.0.0.1") -> str:
    """A Mosquitto configuration: one listener on ``host`` with the credentials in ``out``.

    Started as root, Mosquitto would drop to its own user, who cannot read the owner's
    0600 files: it is told to stay the user who wrote them.
    """
    return (
        f"user {pwd.getpwuid(os.getuid()).pw_name}\n"
        f"listener {port} {host}\n"
        "allow_anonymous false\n"
        f"password_file {out / 'passwd'}\n"
        f"acl_file {out / 'acl'}\n"
        "persistence false\n"
        "set_tcp_nodelay true\n"
        "log_dest stderr\nlog_type error\nlog_type warning\n"
    )


def main(argv: list[str]) -> int:
    """Write the compose stack's credentials to ``--out``."""
    p = parser(
        "python -m gcs_tracker.tools.broker_auth",
        "Write fresh broker credentials (passwd, acl, one password file per user).",
    )
    add_flags(p, ["--out"], required=["--out"])
    args = p.parse_args(argv)
    try:
        files = write_credentials(args.out, shared=True)
    except ToolError as exc:
        print(f"broker_auth: {exc}", file=sys.stderr)
        return 1
    written = [args.out / "passwd", args.out / "acl", *files.values()]
    print("wrote " + ", ".join(str(f) for f in written))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
