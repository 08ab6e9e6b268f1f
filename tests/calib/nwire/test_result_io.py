"""The calibration-result reader used by ``uscal shape`` and ``uscal validate``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from uscal._errors import InputError
from uscal.calib.nwire.result_io import read_calibration_json


def write(tmp_path, data, name="result.json"):
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return path


MATRIX = [[0.0, 0.1, 0.0, 5.0], [0.12, 0.0, 0.0, -3.0], [0.0, 0.0, -1.0, 2.0], [0, 0, 0, 1]]


def test_reads_the_chain(tmp_path):
    path = write(tmp_path, {"schema": "uscal.nwire/1", "ImageToProbe": MATRIX,
                            "image_size": [640, 480], "tracker_lag_s": 0.012, "other": {}})
    chain = read_calibration_json(path)
    np.testing.assert_allclose(chain.image_to_probe, MATRIX)
    assert chain.image_size == (640, 480) and chain.tracker_lag_s == 0.012
    assert chain.spacing_mm_per_px == pytest.approx((0.12, 0.1))
    minimal = read_calibration_json(write(tmp_path, {"schema": "uscal.nwire/1",
                                                     "ImageToProbe": MATRIX}, "min.json"))
    assert minimal.image_size is None and minimal.tracker_lag_s == 0.0
    minimal.check_image_size((1, 1))  # no size recorded: anything goes
    with pytest.raises(InputError, match=r"image_size is 640x480 px but the sweep"):
        chain.check_image_size((320, 240), what="the sweep")


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ("{not json", "not JSON"),
        ([1, 2], "expected a JSON object"),
        ({"schema": "uscal.truth/1", "ImageToProbe": MATRIX}, "schema must be 'uscal.nwire/1'"),
        ({"schema": "uscal.nwire/1"}, "no ImageToProbe"),
        ({"schema": "uscal.nwire/1", "ImageToProbe": "eye"}, "must be a 4x4 array|shape"),
        ({"schema": "uscal.nwire/1", "ImageToProbe": [*MATRIX[:3], [0, 0, 1, 1]]}, "last row"),
        ({"schema": "uscal.nwire/1", "ImageToProbe": [[1, 0, 0, 0], [2, 0, 0, 0],
                                                       [3, 0, 0, 0], [0, 0, 0, 1]]}, "sy = 0"),
        ({"schema": "uscal.nwire/1", "ImageToProbe": MATRIX, "image_size": [640]}, "image_size"),
        ({"schema": "uscal.nwire/1", "ImageToProbe": MATRIX, "tracker_lag_s": "5 ms"},
         "tracker_lag_s must be a number"),
    ],
)
def test_refuses_bad_files(tmp_path, data, message):
    path = write(tmp_path, data)
    with pytest.raises(InputError, match=f"result.json: .*({message})"):
        read_calibration_json(path)
    with pytest.raises(InputError, match="no such file"):
        read_calibration_json(tmp_path / "missing.json")


def test_uncertainty_block(tmp_path):
    base = {"schema": "uscal.nwire/1", "ImageToProbe": MATRIX}
    chain = read_calibration_json(write(tmp_path, {**base, "uncertainty": {
        "parameters": ["tx_mm", "ty_mm"], "covariance": [[0.1, 0], [0, 0.2]]}}))
    assert chain.parameter_names == ("tx_mm", "ty_mm")
    np.testing.assert_allclose(chain.parameter_covariance, [[0.1, 0], [0, 0.2]])
    empty = read_calibration_json(write(tmp_path, {**base, "uncertainty": {}}))
    assert empty.parameter_names is None
    bad = write(tmp_path, {**base, "uncertainty": {"parameters": ["a"], "covariance": [[1, 2]]}})
    with pytest.raises(InputError, match=r"uncertainty.covariance must be a finite 1x1 matrix"):
        read_calibration_json(bad)
