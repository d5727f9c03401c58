"""`tenslab view`: a run's recording in rerun, on the view asked for; --web serves it to browsers."""

from __future__ import annotations

import subprocess
import sys

import click

from .run_cmd import _runs_dir, runs_dir_option


@click.command("view")
@click.argument("run_spec", metavar="RUN")
@click.option("--tab", metavar="NAME", help="The tab to open: a word of its name ('glance', 'lengths', 'report', "
                                            "...) or its number (1 = the first). Default: the first.")
@click.option("--web", is_flag=True, help="Serve rerun's web viewer instead of opening a window: open the printed "
                                          "address in a browser (no display needed here).")
@click.option("--bind", default="127.0.0.1", show_default=True, metavar="IP",
              help="With --web: the address to serve on. The default serves this machine only; 0.0.0.0 serves "
                   "every machine that can reach this one (a lab's network: anyone there can watch).")
@click.option("--web-port", type=click.IntRange(1, 65535), metavar="PORT",
              help="With --web: the page's port (default: a free one).")
@click.option("--data-port", type=click.IntRange(1, 65535), metavar="PORT",
              help="With --web: the port the page downloads the recording from (default: a free one).")
@runs_dir_option
def view(run_spec, tab, web, bind, web_port, data_port, runs_dir):
    """Open a run's recording in rerun on the view asked for (--web: in a browser).

    \b
    Examples:
      tenslab view 20261221-132021-table3 --tab glance   # the Table 3 tab, in rerun's window
      tenslab view runs/20261221-132021-table3 --web     # prints http://127.0.0.1:PORT/?url=...
      tenslab view RUN --web --bind 0.0.0.0 --web-port 9090   # for the lab's other machines

    RUN is a run folder or its id (as `tenslab runs` lists them). The recording is made
    afresh from the run's journal into a temporary folder: the run folder is not changed.
    With --web the first line printed is the page's address, and the command serves it
    until Ctrl-C.
    """
    from ..runner.store import RunFolder
    from ..runner.view import WebView, prepare
    run = RunFolder.open(run_spec, _runs_dir(runs_dir))
    click.echo(f"making the recording of run {run.path.name} from its journal ...", err=True)
    shown = prepare(run, tab)
    with shown.folder:
        if not web:
            sys.exit(subprocess.call(shown.native_command()))
        served = WebView(shown, bind, web_port, data_port)
        try:
            click.echo(f"web viewer: {served.url}")
            click.echo("serving until Ctrl-C", err=True)
            sys.stdout.flush()
            _serve(served.command)
        finally:
            served.close()


def _serve(command: list[str]) -> None:
    page = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        code = page.wait()
    except KeyboardInterrupt:
        page.terminate()
        page.wait(10)
        sys.exit(130)
    raise click.ClickException(f"rerun's web viewer exited ({code}) before Ctrl-C")
