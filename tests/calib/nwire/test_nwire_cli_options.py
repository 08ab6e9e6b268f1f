"""`uscal nwire` options: --bootstrap (covariance check, reproducibility) and --noise-model."""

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


def test_noise_model_option_reaches_the_fit(
    real_capture_path: Path, fcal20_config_path: Path, tmp_path: Path
) -> None:
    """--noise-model frame fits by GLS: the frame-clustered model keeps the image plane
    nearer the probe's z axis than the default on this capture (docs/nwire.md)."""
    import numpy as np

    results = {}
    for model in ("independent", "frame"):
        out = tmp_path / f"{model}.json"
        argv = ["nwire", str(real_capture_path), "--config", str(fcal20_config_path)]
        assert main([*argv, "-o", str(out), "--noise-model", model]) == 0
        results[model] = json.loads(out.read_text())
    assert results["independent"]["noise_model"] == "independent"
    assert results["frame"]["noise_model"] == "frame"
    tilt = {
        m: np.degrees(np.arccos(abs(np.asarray(r["ImageToProbe"])[2, 2])))
        for m, r in results.items()
    }
    assert tilt["frame"] < 3.0 < tilt["independent"]
