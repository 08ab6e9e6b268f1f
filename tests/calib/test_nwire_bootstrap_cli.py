"""`uscal nwire --bootstrap`: block-bootstrap check of the covariance and the reproducibility."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from uscal.cli import main


def test_bootstrap_adds_reproducibility(
    real_capture_path: Path, fcal20_config_path: Path, tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    out = tmp_path / "result.json"
    code = main([
        "nwire", str(real_capture_path), "--config", str(fcal20_config_path),
        "-o", str(out), "--bootstrap", "30",
    ])
    assert code == 0
    printed = capsys.readouterr().out
    assert "95% radius" in printed and "reproducibility (CR" in printed
    unc = json.loads(out.read_text())["uncertainty"]
    boot = unc["bootstrap"]
    assert boot["resamples"] == 30 and boot["failures"] == 0
    # the resampled spread must be of the order of the frame-clustered sd (DESIGN.md step 5):
    # neither zero nor wildly larger
    ratios = boot["sd_ratio_to_capture"]
    assert all(0.3 < r < 3.0 for r in ratios)
    cr = unc["cr_mm"]
    assert 0.0 < cr["centre"] <= max(cr["corners"]) < 2.0


def test_too_few_resamples_is_a_usage_error(
    real_capture_path: Path, fcal20_config_path: Path, tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    out = tmp_path / "result.json"
    with pytest.raises(SystemExit) as exc:
        main([
            "nwire", str(real_capture_path), "--config", str(fcal20_config_path),
            "-o", str(out), "--bootstrap", "5",
        ])
    assert exc.value.code == 2
    assert "need at least 20 resamples" in capsys.readouterr().err
    assert not out.exists()
