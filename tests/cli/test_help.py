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


def test_help_lists_the_stages_choices():
    """The CLI names some stage constants literally (so that --help imports no stage): they must agree."""
    from fusedge.cli import cmd_fit_transform, cmd_reconstruct_laser
    from fusedge.geometry.transforms import MODELS
    from fusedge.reconstruct.laser.registration import REFINE_METHODS
    from fusedge.reconstruct.laser.stripes import METHODS

    assert cmd_fit_transform.MODELS_HELP == ", ".join(MODELS)
    assert cmd_reconstruct_laser.STRIPE_METHODS_HELP == ", ".join(METHODS)
    assert cmd_reconstruct_laser.ICP_METHODS_HELP == ", ".join(REFINE_METHODS)
