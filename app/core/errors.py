"""The two families of errors, kept apart because they are handled in different places.

`UserError`: something the user can fix before running again (a bad flag, an unreachable host, a
malformed file). It is raised before or between motions; the CLI prints it as one line and exits
non-zero. `Fault`: something that goes wrong while the rig runs (a refused pose, a protective stop, a
lost frame). The episode loop handles faults step by step; one that it cannot handle ends the run,
and the CLI prints it as one line too.
"""


class UserError(Exception):
    """A problem with the user's input or setup (bad flag, unreachable host, bad file)."""

    exit_code = 1


class Fault(Exception):
    """A runtime fault of the rig or the world during a run (arm, gripper, camera, motion guard)."""

    exit_code = 1


class InvalidValue(UserError):
    """A value that a dataclass of app.core refuses (a limit above the UR5e's, an inverted box): `key`
    names the field (dotted for a nested one, `workspace.reach`), `why` says what is wrong, so that the
    loader of a file can put the file's name and its own key in front (`rig.toml: settings.max_speed: ...`)."""

    def __init__(self, key: str, why: str):
        super().__init__(one_line(f"{key}: {why}"))
        self.key, self.why = key, why


ONE_LINE_LIMIT = 400  # characters of a value quoted in a message


def one_line(text: str, limit: int = 2000) -> str:
    """`text` as one printable line: control characters, line breaks and lone surrogates escaped (a key
    or a path from a hostile file cannot start a second line or break the console's encoding), and cut
    to `limit` characters."""
    text = "".join(c if c.isprintable() else c.encode("unicode_escape", "backslashreplace").decode("ascii")
                   for c in str(text))
    return text if len(text) <= limit else text[: limit - 3] + "..."


def shown(value) -> str:
    """A value quoted in a message: its repr, bounded in depth and length (a value from a file may be
    nested thousands deep or a megabyte long), on one line."""
    import reprlib

    r = reprlib.Repr()
    r.maxlevel, r.maxstring, r.maxother, r.maxlist, r.maxdict, r.maxlong = 3, 60, 60, 6, 6, 40
    try:
        text = r.repr(value)
    except (ValueError, RecursionError):  # an int past Python's 4300 digits, a structure nested past its stack
        text = f"<a {type(value).__name__} too large to show>"
    return one_line(text, ONE_LINE_LIMIT)


def worker_died(what: str) -> Fault:
    """A pool's worker process ended without a word (SIGKILL, the kernel's out-of-memory killer): the
    one line that says so. What finished is on disk already, so the same command resumes."""
    return Fault(f"a {what} worker process died (killed, or out of memory); what finished is kept: "
                 "rerun the same command to go on")
