"""tools/paper_tables.py flags exactly the paper's known printing errors (the reference JSON's notes)."""

from __future__ import annotations

import json
import subprocess
import sys

from support import REPO, cli_env


def test_paper_tables_tool_flags_the_known_misprints_and_nothing_else():
    result = subprocess.run([sys.executable, str(REPO / "tools" / "paper_tables.py"), "--json"],
                            capture_output=True, text=True, env=cli_env(), timeout=60, check=True)
    flagged = json.loads(result.stdout)["disagreements"]
    rows = sorted({f.split(":")[0] for f in flagged})
    # Table 4 rounds |V_R| (129.595 -> ~129.8, 89.658 -> ~89.8); Table 5 misprints rows 5 and 6.
    assert rows == ["Table 4 row 7", "Table 4 row 8", "Table 5 row 5", "Table 5 row 6"]
    assert len(flagged) == 6
