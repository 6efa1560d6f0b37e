"""scripts/mutation.py's --recheck applies a survivor's recorded diff to the module as it is now."""

import importlib.util
from pathlib import Path

import pytest

SPEC = importlib.util.spec_from_file_location("mutation", Path(__file__).parent.parent / "scripts" / "mutation.py")
mutation = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(mutation)

SOURCE = "def f(x):\n    if x < 3:\n        return 0\n    return x - 1\n\n\ndef g(x):\n    return x - 1\n"
DIFF = """--- mutation diff ---
--- a/m.py
+++ b/m.py
@@ -6,3 +6,3 @@
 
 def g(x):
-    return x - 1
+    return x + 1
"""


def test_a_recorded_diff_changes_the_line_it_names_and_no_other():
    mutated = mutation.apply_diff(SOURCE, DIFF)
    assert mutated == SOURCE.replace("def g(x):\n    return x - 1", "def g(x):\n    return x + 1")
    assert "    return x - 1\n\n" in mutated  # f's identical line is left alone


def test_a_diff_that_no_longer_matches_is_refused():
    with pytest.raises(ValueError, match="does not match"):
        mutation.apply_diff(SOURCE.replace("def g", "def h"), DIFF)
