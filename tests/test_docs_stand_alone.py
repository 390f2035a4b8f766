"""Nothing in the project points to documents its users do not have: the
development notes outside the repository or the sections of the original
project's paper. The project's own docs (docs/rules.md, docs/protocol.md,
README.md, sim_ctrl/templates/README.md) are where such references go."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# Built from pieces so that this file does not match itself.
FORBIDDEN = re.compile(
    "|".join(
        [
            "shar" + r"ed/",
            "se" + r"ed ?§",
            "se" + r"ed's",
            "se" + r"ed (Table|Figure) \d",
            "Par" + r"t III",
        ]
    )
)


def project_files() -> list[Path]:
    listed = subprocess.run(
        ["git", "-C", str(ROOT), "ls-files", "--cached", "--others", "--exclude-standard"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    return [ROOT / name for name in listed if (ROOT / name).is_file()]


def test_no_file_points_outside_the_project() -> None:
    hits = []
    for path in project_files():
        try:
            text = path.read_text(encoding="utf-8")
        except (UnicodeDecodeError, OSError):
            continue
        for number, line in enumerate(text.splitlines(), start=1):
            if FORBIDDEN.search(line):
                hits.append(f"{path.relative_to(ROOT)}:{number}: {line.strip()}")
    assert not hits, "point to the project's docs instead:\n" + "\n".join(hits)


def test_the_rules_and_protocol_docs_exist_and_are_linked() -> None:
    for name in ("docs/rules.md", "docs/protocol.md", "docs/agents.md", "docs/simulator.md"):
        assert (ROOT / name).is_file(), name
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert "docs/rules.md" in readme and "docs/protocol.md" in readme
    rules = (ROOT / "docs/rules.md").read_text(encoding="utf-8")
    for words in ("| Additional base", "−20", "Late deliveries keep their step points", "streams"):
        assert words in rules, words
