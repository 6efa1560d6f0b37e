"""--methods entries with their own switches (NAME/-ADDITION/+ADDITION), the global --with / --without
beside them, and --leave-one-out's expansion: what each entry runs and the label it is recorded under."""

import pytest

from app.core.errors import UserError
from app.policy.additions import ADDITIONS, DERI_BOT_ADDITIONS, EVERY_ADDITION
from app.policy.registry import get_method, leave_one_out, parse_methods, resolve_entries


def _keys(text, with_=None, without=None, protocol="settle"):
    return [key for _, _, key in resolve_entries(parse_methods(text), with_, without, protocol)]


def test_an_entry_names_its_method_and_its_own_switches():
    plain, dropped, both = parse_methods("deri-igp-gip, deri-igp-gip/-rope-guard/-tether-guard, deri-bot/+settle/-set-up")
    assert plain.method is get_method("deri-igp-gip") and plain.with_ == () and plain.without == ()
    assert dropped.method is get_method("deri-igp-gip") and dropped.without == ("rope-guard", "tether-guard")
    assert both.with_ == ("settle",) and both.without == ("set-up",)
    assert dropped.text == "deri-igp-gip/-rope-guard/-tether-guard"


def test_each_entry_runs_its_own_additions_under_its_own_label():
    resolved = resolve_entries(parse_methods("deri-igp-gip,deri-igp-gip/-rope-guard,tda"), protocol="settle")
    (_, full, full_key), (_, dropped, dropped_key), (_, none, tda_key) = resolved
    assert full == EVERY_ADDITION and dropped == EVERY_ADDITION - {"rope-guard"} and none == frozenset()
    assert [full_key, dropped_key, tda_key] == ["deri-igp-gip", "deri-igp-gip --without rope-guard", "tda"]


def test_the_global_switches_apply_to_every_entry_that_takes_them_and_an_entrys_own_wins():
    keys = _keys("deri-igp-gip,deri-igp-gip/+settle,deri-igp-gip/-dead-end,deri-igp-paper-gip,tda", without="settle")
    assert keys == ["deri-igp-gip --without settle", "deri-igp-gip", "deri-igp-gip --without settle,dead-end",
                    "deri-igp-paper-gip", "tda"]
    # under the paper protocol settle is off in every entry: dropping it names nothing
    assert _keys("deri-igp-gip/-settle", protocol="paper") == ["deri-igp-gip"]


def test_leave_one_out_adds_one_entry_per_addition_each_entry_of_ours_runs():
    for protocol, dropped in (("settle", EVERY_ADDITION), ("paper", EVERY_ADDITION - {"settle"})):
        entries = leave_one_out(parse_methods("deri-igp-gip,tda,deri-bot"), protocol=protocol)
        keys = [key for _, _, key in resolve_entries(entries, protocol=protocol)]
        gip = ["deri-igp-gip"] + [f"deri-igp-gip --without {n}" for n in ADDITIONS if n in dropped]
        bot = ["deri-bot"] + [f"deri-bot --without {n}" for n in ADDITIONS if n in DERI_BOT_ADDITIONS & dropped]
        assert keys == gip + ["tda"] + bot, protocol


def test_leave_one_out_drops_one_more_from_an_entry_with_switches_and_lists_no_row_twice():
    entries = leave_one_out(parse_methods("deri-igp-gip/-let-go,deri-igp-gip/-let-go/-set-up"), protocol="paper")
    keys = [key for _, _, key in resolve_entries(entries, protocol="paper")]
    first = [f"deri-igp-gip --without {n},let-go" for n in ("own-rope", "rope-guard", "tether-guard", "dead-end")]
    second = [f"deri-igp-gip --without {n},set-up,let-go" for n in ("own-rope", "rope-guard", "tether-guard")]
    assert keys == (["deri-igp-gip --without let-go", *first, "deri-igp-gip --without set-up,let-go", *second,
                     "deri-igp-gip --without set-up,dead-end,let-go"])  # the set-up row is listed already
    # an addition an entry switched on itself is dropped by its own row, not refused
    on = leave_one_out(parse_methods("deri-bot/+set-up"), protocol="settle")
    assert [e.text for e in on][1:] == ["deri-bot/+set-up/-settle", "deri-bot/-set-up", "deri-bot/+set-up/-dead-end"]


@pytest.mark.parametrize("text, with_, without, protocol, says", [
    ("tda/-settle", None, None, "settle", "'tda/-settle': tda takes no switches"),
    ("deri-igp-paper-gip/-rope-guard", None, None, "settle", "deri-igp-paper-gip takes no switches"),
    ("deri-igp-gip/-rope-gard", None, None, "settle", "unknown addition 'rope-gard'; valid: " + ", ".join(ADDITIONS)),
    ("deri-igp-gip/rope-guard", None, None, "settle", "each switch is /-ADDITION or /+ADDITION"),
    ("deri-igp-gip/-settle/+settle", None, None, "settle", "names settle more than once"),
    ("deri-bot/-let-go", None, None, "settle", "deri-bot cannot take let-go"),
    ("deri-igp-gip/+settle", None, None, "paper", "under --protocol paper no method may stop early"),
    ("deri-igp-gip,deri-igp-gip", None, None, "settle", "names deri-igp-gip more than once"),
    ("deri-igp-gip,deri-igp-gip/+settle", None, None, "settle",
     "'deri-igp-gip' and 'deri-igp-gip/+settle' both run 'deri-igp-gip'"),
    ("deri-igp-gip,deri-igp-gip/-settle", None, None, "paper", "both run 'deri-igp-gip' under --protocol paper"),
    ("tda,deri-igp-paper-gip", None, "settle", "settle", "tda takes no --with/--without"),
    ("deri-igp-gip,deri-bot", None, "let-go", "settle", "deri-bot cannot take let-go"),
])
def test_a_bad_entry_is_one_line_naming_what_is_wrong(text, with_, without, protocol, says):
    with pytest.raises(UserError) as error:
        resolve_entries(parse_methods(text), with_, without, protocol)
    assert says in str(error.value) and "\n" not in str(error.value)
