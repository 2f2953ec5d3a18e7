"""The README's worked examples, run as written: every line of the output the README shows must
be printed by its commands (a change of the model or the kernel that moves a number shows here,
instead of leaving the README to say what a user no longer gets)."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"


def examples():
    """(first command, commands, shown output lines) of each bash block in the README that an
    output block follows."""
    blocks = re.findall(r"```(\w*)\n(.*?)```", (ROOT / "README.md").read_text(), flags=re.S)
    out = []
    for (lang, body), (next_lang, shown) in zip(blocks, blocks[1:]):
        if lang != "bash" or next_lang != "" or "python3 -m lapsim" not in body:
            continue
        commands = [c.strip() for c in body.replace("\\\n", " ").splitlines() if c.strip()]
        out.append((commands[0], commands, [line.rstrip() for line in shown.splitlines() if line.strip()]))
    return out


EXAMPLES = examples()
FAST = ("lapsim compare",)      # the others run a Monte Carlo or a diagnosis: 10 s to minutes


def _params():
    for first, commands, shown in EXAMPLES:
        marks = [] if any(f in first for f in FAST) else [pytest.mark.slow]
        yield pytest.param(commands, shown, marks=marks, id=" ".join(first.split()[2:4]))


def test_the_readme_has_its_worked_examples():
    assert len(EXAMPLES) >= 4, [e[0] for e in EXAMPLES]


@pytest.mark.parametrize("commands,shown", list(_params()))
def test_readme_example_prints_what_the_readme_shows(commands, shown, tmp_path):
    if any("../shared/" in c for c in commands) and not (SHARED / "data" / "aim_sfj_fuji").is_dir():
        pytest.skip(f"the real logs are not here ({SHARED / 'data' / 'aim_sfj_fuji'} is absent)")
    printed = []
    for command in commands:
        # the README's paths are relative to the project root; outputs go to tmp_path
        args = [a.replace("../shared/", f"{SHARED}/").replace("python/lapsim/data/", f"{ROOT}/python/lapsim/data/")
                for a in shlex.split(command)]
        assert args[:3] == ["python3", "-m", "lapsim"], command
        run = subprocess.run([sys.executable, *args[1:]], cwd=tmp_path, capture_output=True, text=True, timeout=900)
        assert run.returncode == 0, f"{command}: {run.stderr[-2000:]}"
        printed += [line.rstrip() for line in run.stdout.splitlines()]
    missing = [line for line in shown if line not in printed]
    assert not missing, "the README shows lines its commands no longer print:\n" + "\n".join(missing) + \
        "\nprinted:\n" + "\n".join(printed)
