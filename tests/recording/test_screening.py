"""Survey comments screened for contact details: what is flagged, what is not, what redaction keeps."""

import pytest

from app.recording.screening import EMAIL, PHONE, find_personal_data, redact


@pytest.mark.parametrize("text, found", [
    ("write to zq.private@mailbox.example please", [EMAIL]),
    ("jane (at) uni-x (dot) de", [EMAIL]),
    ("jane dot doe at gmail dot com", [EMAIL]),
    ("Zeb.Q @ Mail.Uni-X.DE", [EMAIL]),
    ("call +44 20 7946 0958", [PHONE]),
    ("(555) 123-4567 after six", [PHONE]),
    ("0176/12345678", [PHONE]),
    ("0049 176 1234 5678 or me@x.org", [EMAIL, PHONE]),
    ("it took 4.11 steps and 0.126 m", []),
    ("on 2026-12-20 the robot was slow", []),  # an ISO date is not a phone number
    ("I was at home. Fine.", []),
    ("the robot looked at the box, then at me", []),
    ("P001 pulled twice in 20 s", []),
    ("", []),
])
def test_what_a_comment_is_flagged_for(text, found):
    assert find_personal_data(text) == found


def test_redaction_keeps_the_rest_of_the_comment_and_nothing_it_found():
    text = "good robot; call me on +44 20 7946 0958 or mail zq@example.org, on 2026-12-20"
    redacted = redact(text)
    assert redacted == "good robot; call me on [phone number removed] or mail [e-mail address removed], on 2026-12-20"
    assert find_personal_data(redacted) == []


@pytest.mark.parametrize("text, found", [
    ("a" * 10_000, []), ("a." * 5_000, []), ("a at " * 2_000, []), ("a@" * 5_000, []),
    ("1" * 10_000, []),  # more digits than any phone number has
    ("a" * 9_000 + " x@y.org", [EMAIL]), ("a." * 4_000 + " +44 20 7946 0958", [PHONE]),
])
def test_comments_of_the_longest_length_are_screened_right(text, found):
    """Texts of a survey comment's longest length, built to make backtracking patterns explode (a
    hang would stop the suite); the patterns are possessive and bounded, so the answer comes back."""
    assert find_personal_data(text) == found
    assert redact(text).count("removed]") == len(found)
