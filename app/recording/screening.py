"""Screening free text (a survey comment) for contact details that identify a person.

A participant may type their e-mail address or phone number into a comment ("mail me the results at
...") although the session holds only pseudonymous data. `find_personal_data` names what a text seems
to hold; `redact` replaces each finding with a placeholder, so that what is stored or exported keeps
the rest of the comment. The patterns err on the side of flagging: a flagged text that holds nothing
personal (a long number) is kept as typed only when the experimenter says so.
"""

from __future__ import annotations

import re

EMAIL = "e-mail address"
PHONE = "phone number"

# name@host.tld, also written out: "name (at) host (dot) org", "jane dot doe at host dot com".
# Possessive, bounded repetitions, tried only where a word starts: a 10,000-character comment is
# screened in linear time (an e-mail's local part has at most 64 characters, RFC 5321).
_AT = r"(?:\s*+(?:@|\(at\)|\[at\]|\{at\})\s*+|\s++at\s++)"
_DOT = r"(?:\.|\s*+(?:\(dot\)|\[dot\])\s*+|\s++dot\s++)"
_EMAIL = re.compile(rf"(?<![\w+%.-])[\w+%-]{{1,64}}+(?:{_DOT}[\w+%-]{{1,64}}+){{0,8}}+{_AT}"
                    rf"[\w-]{{1,63}}+(?:{_DOT}[\w-]{{1,63}}+){{1,8}}+", re.IGNORECASE)
# 7 to 15 digits (ITU-T E.164 allows at most 15) with the separators people type: spaces, dots,
# dashes, slashes and brackets; an optional leading + or 00.
_PHONE = re.compile(r"(?<![\w])(?:\+|00)?\(?\d(?:[\s().\-/]{0,3}\d){6,14}(?![\w])")
_DATE = re.compile(r"\d{4}-\d{2}-\d{2}")  # an ISO date is not a phone number
PLACEHOLDERS = {EMAIL: "[e-mail address removed]", PHONE: "[phone number removed]"}


def find_personal_data(text: str) -> list[str]:
    """What `text` seems to hold, in a fixed order: EMAIL, PHONE (each at most once)."""
    found = []
    if _EMAIL.search(text):
        found.append(EMAIL)
    if any(not _DATE.fullmatch(m.group()) for m in _PHONE.finditer(_EMAIL.sub(" ", text))):
        found.append(PHONE)
    return found


def redact(text: str) -> str:
    """`text` with every e-mail address and phone number replaced by a placeholder."""
    text = _EMAIL.sub(PLACEHOLDERS[EMAIL], text)
    return _PHONE.sub(lambda m: m.group() if _DATE.fullmatch(m.group()) else PLACEHOLDERS[PHONE], text)


def described(found: list[str]) -> str:
    """What was found, as a sentence says it: "an e-mail address and a phone number"."""
    return " and ".join(("an " if kind[:1].lower() in tuple("aeiou") else "a ") + kind for kind in found)
