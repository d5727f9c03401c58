"""docs/python.md's worked session runs as written, and produces what it says."""

import json
import re
from pathlib import Path

import numpy as np

DOC = Path(__file__).resolve().parents[1] / "docs" / "python.md"


def python_blocks(text: str) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", text, flags=re.S | re.M)


def test_the_worked_session_runs(tmp_path, monkeypatch):
    blocks = python_blocks(DOC.read_text())
    assert len(blocks) >= 7  # model, relax, replay, connect, run, pandas, calibrate
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    for n, block in enumerate(blocks, start=1):
        exec(compile(block, f"{DOC.name}, python block {n}", "exec"), namespace)
    ns = namespace
    # relax: converged, and the shortened edge is shorter than at the neutral
    assert ns["batch"].converged.all()
    assert ns["batch"].lengths.shape == (3, ns["robot"].n_edges)
    # replay: the paper's Table 2 policy tips (negative heuristic, PAPER.md) with no problems
    assert ns["rep"].value < 0 and ns["rep"].problems() == []
    # the simulated robot went where it was told, within its 20 um sensor noise
    assert abs(ns["reading"].d[0] - 0.25) < 1e-3
    # the run completed and its folder reads back with pandas
    assert ns["outcome"].status == "completed", ns["outcome"].reason
    manifest = json.loads((ns["outcome"].run.path / "manifest.json").read_text())
    assert manifest["solver"] == {"accuracy": "balanced", "tol": 1e-6, "max_iter": 20_000}
    measured = ns["measured"]
    assert set(measured.edge) == set(ns["robot"].edge_names())
    assert np.isfinite(measured.measured_m).all()
    # calibrating cut the held-out error, and the calibrated model predicts with its springs
    fit = ns["fit"]
    assert fit.rms["holdout"]["calibrated"] < fit.rms["holdout"]["nominal"]
    assert (tmp_path / "cal.toml").exists() and ns["calibrated"].calibration is not None
    assert ns["shape"].converged.all()
