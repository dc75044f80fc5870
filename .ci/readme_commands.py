"""Prints one command of the README's set-up section, exactly as the README writes it.

The section (the `## Set-up` heading up to the next heading of that level) holds exactly two fenced bash
blocks of one command each: the main job, then the test suite. `python3 .ci/readme_commands.py main|test`
prints that command; anything else in the section's shape fails with one line and exit code 2, so a README
edit that breaks the contract breaks CI instead of being silently skipped."""

import re
import sys
from pathlib import Path

README = Path(__file__).resolve().parent.parent / "README.md"


def setup_commands(text: str) -> list[str]:
    section = re.search(r"^## Set-up\b.*?$(.*?)(?=^## )", text, flags=re.M | re.S)
    if not section:
        raise ValueError("README.md has no '## Set-up' section")
    blocks = re.findall(r"^```bash\n(.*?)^```", section.group(1), flags=re.M | re.S)
    commands = [b.strip() for b in blocks]
    if len(commands) != 2 or any("\n" in c or not c for c in commands):
        raise ValueError(f"README.md's set-up section must hold exactly two one-line bash commands (found {len(commands)} blocks)")
    return commands


def main() -> int:
    which = sys.argv[1] if len(sys.argv) == 2 else ""
    if which not in ("main", "test"):
        print("usage: readme_commands.py main|test", file=sys.stderr)
        return 2
    try:
        commands = setup_commands(README.read_text(encoding="utf-8"))
    except ValueError as e:
        print(f"readme_commands.py: {e}", file=sys.stderr)
        return 2
    print(commands[0 if which == "main" else 1])
    return 0


if __name__ == "__main__":
    sys.exit(main())
