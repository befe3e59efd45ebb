"""Every command answers --help (exit 0) and has its page in docs/commands/."""

from pathlib import Path

import pytest

COMMANDS = [
    ["measure"], ["repeat"], ["fit-transform"], ["demo"], ["fuse"],
    ["sim", "plate"], ["sim", "block"], ["sim", "laser"], ["sim", "fringe"],
    ["reconstruct", "laser"], ["reconstruct", "fringe"], ["calibrate", "camera"],
]


@pytest.mark.parametrize("cmd", COMMANDS, ids=lambda c: " ".join(c))
def test_help_and_docs_page(cli, cmd):
    code, out, _ = cli(*cmd, "--help")
    assert code == 0 and "Usage" in out
    page = Path(__file__).resolve().parents[2] / "docs" / "commands" / f"{'-'.join(cmd)}.md"
    assert f"fusedge {' '.join(cmd)}" in page.read_text()


def test_unknown_command_exits_2(cli):
    code, _, err = cli("frobnicate")
    assert code == 2
