"""The CLI loads only what a command needs (issue 13): `tenslab --help` lists every command
from tenslab.cli.COMMANDS without importing a command module, and a `tenslab relax` process
imports no other command, no pandas, rerun or scipy.optimize, and no numba (its single solves
are the kernel's numpy port)."""

import importlib
import json
import pkgutil
import subprocess
import sys

import click
import pytest
from click.testing import CliRunner

import tenslab.cli
from tenslab.cli import COMMANDS, main

COMMAND_MODULES = sorted(m.name for m in pkgutil.iter_modules(tenslab.cli.__path__) if m.name.endswith("_cmd"))


def defined_top_level_commands() -> dict:
    """{name: command} of every click command a tenslab/cli/*_cmd.py module defines that is
    not a subcommand of a group there: what `tenslab` must offer."""
    found = {}
    for name in COMMAND_MODULES:
        module = importlib.import_module(f"tenslab.cli.{name}")
        commands = [v for v in vars(module).values() if isinstance(v, click.Command)]
        below = {id(sub) for group in commands if isinstance(group, click.Group) for sub in group.commands.values()}
        found.update({cmd.name: cmd for cmd in commands if id(cmd) not in below})
    return found


def test_every_defined_command_is_registered_and_listed():
    defined = defined_top_level_commands()
    assert set(defined) == set(COMMANDS)  # a command missing from COMMANDS (or a stale entry) fails here
    for name, cmd in defined.items():
        assert main.get_command(None, name) is cmd
    result = CliRunner().invoke(main, ["--help"])
    assert result.exit_code == 0
    listed = result.output.split("Commands:\n", 1)[1].splitlines()
    assert [line.split()[0] for line in listed if line.startswith("  ") and not line.startswith("   ")] == sorted(defined)


@pytest.mark.parametrize("limit", [20, 45, 60, 74, 120, 200])
def test_summaries_are_the_commands_own(limit):
    # --help shows COMMANDS' summaries: they must shorten to what the loaded command's help does
    for name, cmd in defined_top_level_commands().items():
        summary = click.Command(name, help=COMMANDS[name][1])
        assert summary.get_short_help_str(limit) == cmd.get_short_help_str(limit), name


def imports_of(args) -> dict:
    """sys.modules, and the numba functions holding compiled code, after `tenslab ARGS` in a
    process of its own."""
    code = f"""if True:
        import json, sys
        from tenslab.cli import main
        try:
            main({list(args)!r})
            status = 0
        except SystemExit as exc:
            status = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        modules = sorted(sys.modules)  # (before numba is imported below to look for compiled code)
        from numba.core.registry import CPUDispatcher
        compiled = sorted(f"{{v.py_func.__module__}}.{{k}}" for m in list(sys.modules.values())
                          if getattr(m, "__name__", "").startswith("tenslab")
                          for k, v in vars(m).items() if isinstance(v, CPUDispatcher) and v.overloads)
        print(json.dumps({{"modules": modules, "compiled": compiled, "status": status}}),
              file=sys.stderr)
    """
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    seen = json.loads(done.stderr.strip().splitlines()[-1])
    # the command itself must have succeeded: a failing one imports less and would pass
    assert seen["status"] == 0, done.stderr
    return seen


def test_help_imports_no_command_module_nor_numpy():
    code = "import sys\nfrom tenslab.cli import main\ntry:\n    main(['--help'])\nexcept SystemExit as exc:\n" \
           "    assert exc.code in (0, None), exc.code\n" \
           "print(' '.join(sorted(sys.modules)), file=sys.stderr)"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    modules = set(done.stderr.split())
    assert "tenslab.cli" in modules
    assert not {f"tenslab.cli.{m}" for m in COMMAND_MODULES} & modules
    assert not {"tenslab.cli.common", "numpy", "numba"} & modules


def test_relax_process_imports_only_what_it_needs():
    seen = imports_of(["relax", "--policy", "table2-mgmc-co", "--json"])
    modules = set(seen["modules"])
    assert "tenslab.cli.relax_cmd" in modules and "tenslab.relax.numpy_dr" in modules
    assert {f"tenslab.cli.{m}" for m in COMMAND_MODULES} & modules == {"tenslab.cli.relax_cmd"}
    unwanted = {"pandas", "pyarrow", "rerun", "scipy.optimize", "matplotlib", "mujoco", "dask", "serial",
                "tenslab.runner", "tenslab.drivers", "tenslab.physics", "tenslab.sweeps",
                "tenslab.calibration.files"}  # (no --calibration given)
    assert not unwanted & modules
    # its two single solves are numpy's port of the kernel (issue 22 item 10): numba, whose
    # start-up costs more than the solves, is never loaded
    assert not {"numba", "llvmlite", "tenslab.relax.kernel"} & modules
    assert seen["compiled"] == []


def test_python_dash_m_tenslab_is_the_cli():
    """`python -m tenslab` runs the command line (tenslab/__main__.py), as `tenslab` does."""
    done = subprocess.run([sys.executable, "-m", "tenslab", "--help"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("Usage: tenslab ") and "Commands:" in done.stdout
    bad = subprocess.run([sys.executable, "-m", "tenslab", "no-such-command"], capture_output=True, text=True,
                         timeout=120)
    assert bad.returncode == 2 and "No such command" in bad.stderr
