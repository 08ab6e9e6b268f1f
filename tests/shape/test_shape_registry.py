"""The shape-filter registry: one entry makes a tracker usable by the API and the CLI."""

from __future__ import annotations

import numpy as np
import pytest

from uscal._errors import InputError
from uscal.calib.nwire.result_io import CalibrationChain
from uscal.cli import build_parser, main
from uscal.shape import registry
from uscal.shape.filters import KalmanFilter
from uscal.shape.reconstruct import reconstruct
from uscal.shape.registry import SHAPE_FILTERS, ShapeFilter


class _CountingKalman(KalmanFilter):
    """A Kalman filter that counts its updates (so the test sees it was the one used)."""

    updates = 0

    def update(self, measurement):
        type(self).updates += 1
        return super().update(measurement)


def _method_choices() -> tuple[str, ...]:
    shape = build_parser()._subparsers._group_actions[0].choices["shape"]
    return next(a.choices for a in shape._actions if "--method" in a.option_strings)


def test_registering_a_filter_makes_it_usable_end_to_end(sweep, sweep_files, tmp_path, capsys,
                                                         monkeypatch):
    assert "kf-counting" not in _method_choices()
    with pytest.raises(InputError, match="method must be one of kf, akf, pf; got 'kf-counting'"):
        registry.make_tracker("kf-counting")

    entry = ShapeFilter(lambda *, seed=0, **options: _CountingKalman(**options),
                        "Kalman filter counting its updates", smoothable=False)
    monkeypatch.setitem(SHAPE_FILTERS, "kf-counting", entry)  # removed again at teardown
    _CountingKalman.updates = 0

    truth = sweep.truth
    chain = CalibrationChain(truth.image_to_probe, truth.image_size, truth.tracker_lag_s)
    mine = reconstruct(sweep.sequence, chain, "kf-counting")
    kf = reconstruct(sweep.sequence, chain, "kf")
    assert _CountingKalman.updates == sweep.sequence.n_frames
    assert mine.method == "kf-counting"
    np.testing.assert_array_equal(mine.points_mm, kf.points_mm)  # same filter, same numbers
    with pytest.raises(InputError, match="works with the kf and akf trackers, not kf-counting"):
        reconstruct(sweep.sequence, chain, "kf-counting", smooth=True)

    assert "kf-counting" in _method_choices()
    capsys.readouterr()
    args = ["shape", str(sweep_files["sweep"]), "--calibration", str(sweep_files["calibration"])]
    assert main([*args, "-o", str(tmp_path / "kf.csv"), "--method", "kf"]) == 0
    assert main([*args, "-o", str(tmp_path / "mine.csv"), "--method", "kf-counting"]) == 0
    assert "(kf-counting)" in capsys.readouterr().out
    assert (tmp_path / "mine.csv").read_text() == (tmp_path / "kf.csv").read_text()
    assert main([*args, "-o", str(tmp_path / "x.csv"), "--method", "kf-counting", "--smooth"]) == 2
    assert "--smooth works with --method kf or akf, not kf-counting" in capsys.readouterr().err

    monkeypatch.undo()
    assert "kf-counting" not in _method_choices()
