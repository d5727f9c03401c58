"""`tenslab view`: a run's recording on the tab asked for; --web served to a browser.

The recording is made afresh from the run's journal (the run folder is not touched). The
web test loads the page `tenslab view RUN --web` prints in headless Chromium and takes a
screenshot every few seconds until the recording is drawn: rerun's loading and welcome
screens are greys with white text (measured: at most 1.1 % saturated pixels), the dashboard
drawing a run's robot and plots colours 3 % and more of the page.
"""

from __future__ import annotations

import re
import subprocess
import sys
import urllib.error
import urllib.request

import pytest
from browser import CHROMIUM, Browser, colourful_fraction
from runner_helpers import experiment_text, sim_url, write_experiment

from tenslab.errors import InvalidValue
from tenslab.experiments import load_experiment
from tenslab.runner import session
from tenslab.runner.dashboard import tabs
from tenslab.runner.view import WebView, bind_address, prepare, tab_index

DRAWN = 0.02  # the share of saturated pixels that says the recording is on screen (see above)


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("view")
    out = session.start(load_experiment(write_experiment(tmp, experiment_text(sim_url(watchdog=30)))),
                        runs_dir=tmp / "runs")
    assert out.status == "completed", out.reason
    return out.run


def test_a_tab_is_named_by_number_or_by_a_word_of_its_name():
    names = [t.name for t in tabs("table3")]
    assert tab_index(names, None) == 0
    assert tab_index(names, "2") == 1
    glance = tab_index(names, "GLANCE")
    assert "glance" in names[glance].lower()
    with pytest.raises(InvalidValue, match=rf"--tab {len(names) + 1}: there are {len(names)} tabs: 1 "):
        tab_index(names, str(len(names) + 1))
    with pytest.raises(InvalidValue, match="'nothing-like-it' matches no tab; the tabs: 1 "):
        tab_index(names, "nothing-like-it")


def _active_tab(recording) -> tuple[str, str]:
    """(the active tab's container id, the first tab's) of the Tabs container in a recording's
    blueprint, as `rerun rrd print -vvv` shows them (rerun's own reader of the file)."""
    from tenslab.runner.dashboard import viewer_executable
    text = subprocess.run([viewer_executable(), "rrd", "print", "-vvv", str(recording)], capture_output=True,
                          text=True, check=True).stdout.splitlines()
    for i, line in enumerate(text):
        if "ContainerBlueprint:active_tab" in line and "RowId" in line:
            header = [c.strip(" │") for c in line.split("┆")]
            active, contents = header.index("ContainerBlueprint:active_tab"), header.index("ContainerBlueprint:contents")
            row = next(r for r in text[i:] if "row_" in r)
            cells = [c.strip(" │") for c in row.split("┆")]
            if cells[active].startswith("[container/"):
                first = cells[contents].strip("[").split(",")[0]
                return cells[active].strip("[]"), first
    raise AssertionError(f"{recording}: no Tabs container with an active tab in its blueprint")


def test_the_recording_opens_on_the_tab_asked_for_and_the_run_folder_is_unchanged(finished_run):
    before = sorted((p.name, p.stat().st_mtime_ns) for p in finished_run.path.iterdir())
    first, glance = prepare(finished_run), prepare(finished_run, "glance")
    with first.folder, glance.folder:
        assert first.recording.parent != finished_run.path and first.recording.stat().st_size > 0
        active, first_tab = _active_tab(first.recording)
        assert active == first_tab
        active, first_tab = _active_tab(glance.recording)
        assert active != first_tab  # "Table 3 at a glance" is not the first tab
    assert sorted((p.name, p.stat().st_mtime_ns) for p in finished_run.path.iterdir()) == before


def test_bind_must_be_an_address_and_the_web_view_serves_only_its_one_file(finished_run):
    with pytest.raises(InvalidValue, match="--bind 'lab-pc': not an IP address"):
        bind_address("lab-pc")
    shown = prepare(finished_run)
    with shown.folder:
        served = WebView(shown)
        try:
            assert served.url.startswith("http://127.0.0.1:")
            assert "--bind" in served.command and served.command[served.command.index("--bind") + 1] == "127.0.0.1"
            data = re.findall(r"url=([^&]+)", served.url)
            assert len(data) == 1
            rrd = urllib.request.unquote(data[0])
            got = urllib.request.urlopen(rrd, timeout=10)
            assert got.headers["Access-Control-Allow-Origin"] == "*"
            body = got.read()
            assert body == shown.recording.read_bytes()
            with pytest.raises(urllib.error.HTTPError, match="404"):
                urllib.request.urlopen(rrd.replace("recording.rrd", "manifest.json"), timeout=10)
        finally:
            served.close()


@pytest.mark.skipif(CHROMIUM is None, reason="no chromium on this machine (apt-get install chromium)")
def test_the_web_viewer_renders_the_recording_in_headless_chromium(finished_run):
    server = subprocess.Popen([sys.executable, "-m", "tenslab", "view", str(finished_run.path), "--web", "--tab", "glance"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        first = server.stdout.readline()
        assert first.startswith("web viewer: http://127.0.0.1:"), first + server.stderr.read()
        url = first.split(": ", 1)[1].strip()
        best = 0.0
        with Browser() as browser:
            for _, shot in browser.shots(url, every=3.0, seconds=300.0):
                best = max(best, colourful_fraction(shot))
                if best > DRAWN:
                    break
            assert best > DRAWN, f"the page never drew the recording (most colour {best:.3f}); console: {browser.console[-5:]}"
        assert server.poll() is None  # still serving
    finally:
        server.send_signal(2)  # Ctrl-C
        assert server.wait(20) == 130
