"""The shell commands written in the README and the docs still exist and parse.

Running them all would take an hour (the full-size studies), so each documented
``deepc-casadi`` command line is parsed by the real parser and its settings are validated the
way the command would (scenario, tuners, sizes); ``python <script>`` lines must name a file
of the repository. A renamed flag or script fails here.
"""

from __future__ import annotations

import pathlib
import re
import shlex

import pytest

from deepc_casadi import cli
from deepc_casadi.experiments import get_scenario, load_scenario
from deepc_casadi.experiments.commands import parse_tuners
from deepc_casadi.experiments.studies import SENSITIVITY_VALUES

ROOT = pathlib.Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def shell_commands() -> list[tuple[str, str]]:
    """``(page, command)`` for every command in the ```bash blocks of the pages."""
    found = []
    for page in PAGES:
        for block in re.findall(r"```bash\n(.*?)```", page.read_text(encoding="utf-8"), re.S):
            text = re.sub(r"\\\n\s*", " ", block)  # join continued lines
            for line in text.splitlines():
                line = line.split("#", 1)[0].strip()
                for part in line.split("&&"):
                    # drop environment settings and timers in front of the command
                    words = part.split()
                    while words and (re.match(r"^\w+=", words[0]) or words[0] == "export"):
                        words = [] if words[0] == "export" else words[1:]
                    if words[:1] == ["/usr/bin/time"]:
                        words = [w for w in words[1:] if not w.startswith("-")]
                    part = " ".join(words)
                    if part.startswith(("deepc-casadi ", "python ", "python3 ")):
                        found.append((page.name, part))
    return found


COMMANDS = shell_commands()


def test_the_pages_document_commands():
    names = {c.split()[0] for _, c in COMMANDS}
    assert "deepc-casadi" in names and len(COMMANDS) > 10


@pytest.mark.parametrize("page, command", COMMANDS, ids=[f"{p}: {c}" for p, c in COMMANDS])
def test_documented_command_is_valid(page, command, tmp_path):
    argv = shlex.split(command)
    if argv[0].startswith("python"):
        target = argv[1]
        if target == "-m":
            assert argv[2] in ("pytest", "deepc_casadi"), command
            return
        assert (ROOT / target).is_file(), f"{page}: {target} does not exist"
        return
    args = cli._parser().parse_args(argv[1:])  # SystemExit on an unknown flag or value
    if args.command in ("compare", "sweep", "sensitivity", "train"):
        if args.scenario.endswith(".toml"):
            scenario = load_scenario(ROOT / args.scenario)  # a file of the repository
        else:
            scenario = get_scenario(args.scenario)
        args.argv = argv[1:]
        opts = cli._experiment_options(args, str(tmp_path))
        opts.scenario(scenario)  # sizes against the scenario
        if args.command == "compare":
            parse_tuners(args.tuners)
        if args.command == "sensitivity":
            assert args.param in SENSITIVITY_VALUES, command


def test_an_unknown_flag_is_caught():
    with pytest.raises(SystemExit):
        cli._parser().parse_args(["compare", "--sceanrio", "gaussian"])
