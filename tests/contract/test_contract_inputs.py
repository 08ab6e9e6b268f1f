"""Classes 3 and 4 of the error contract: hostile CSV, YAML, timestamps and config values.

Each case either succeeds with finite, valid output or ends as the contract says
(exit 2, one line, no traceback, no file changed or left). Tables and specs are
also generated (hypothesis). The JSON and XML readers, lying sequence headers
and non-rigid transforms have their own suite (the readers' contract).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import yaml
from contract_helpers import BASE, Outcome, Workspace, assert_contract, run_main, tree
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

FIXTURE_OK = [HealthCheck.function_scoped_fixture]  # the work folder is hashed per example
TABLE_OPTIONS = ("--quaternion-columns", "qw,qx,qy,qz", "--quaternion-order", "wxyz")


def assert_ok_or_refused(outcome: Outcome, before: dict[str, str], folder: Path) -> None:
    """Success with finite JSON outputs, or the contract's refusal."""
    if outcome.code != 0:
        assert_contract(outcome, before, folder)
        return
    assert "Traceback" not in outcome.err
    for path in folder.rglob("*.json"):
        if tree(folder).get(path.relative_to(folder).as_posix()) != before.get(
            path.relative_to(folder).as_posix()
        ):
            json.loads(path.read_text(encoding="utf-8"), parse_constant=_no_constant)


def _no_constant(name: str):
    raise AssertionError(f"a written JSON holds {name}")


TIMESTAMP_CASES = [  # (command template, which placeholder gets the bad capture, must refuse)
    (("nwire", "{capture}", "--config", "{config}", "-o", "{out_file}.json"), True),
    (("nwire", "{small}", "--config", "{config}", "--validation", "{capture}",
      "--tracker-lag", "0.01", "-o", "{out_file}.json"), True),
    (("temporal", "{capture}", "-o", "{out_file}.json"), True),
    (("shape", "{capture}", "--calibration", "{result}", "-o", "{out_file}.csv"), False),
    (("info", "{capture}"), False),
    (("info", "{capture}", "--json"), False),
    (("convert", "{capture}", "{out_file}.igs.nrrd"), False),
    (("validate", "{result}", "--capture", "{capture}", "--config", "{config}"), False),
]


@pytest.mark.parametrize("bad", ["ts_nan", "ts_inf", "ts_equal"])
@pytest.mark.parametrize(("template", "refuse"), TIMESTAMP_CASES,
                         ids=[" ".join(t[:2]) + str(i) for i, (t, _) in enumerate(TIMESTAMP_CASES)])
def test_timestamps_nan_inf_or_all_equal(bad, template, refuse, work: Workspace, capsys):
    argv = work.argv(template, capture=str(work.input(bad)))
    before = work.snapshot()
    outcome = run_main(argv, capsys)
    if refuse:
        assert_contract(outcome, before, work.root, r"timestamps")
    else:
        assert_ok_or_refused(outcome, before, work.root)


@pytest.mark.parametrize("bad", ["ts_nan", "ts_inf", "ts_equal"])
def test_landmark_recording_timestamps(bad, work: Workspace, capsys):
    argv = work.argv(BASE["register-phantom"], landmarks=str(work.input(f"landmarks_{bad}")))
    before = work.snapshot()
    # non-finite values are refused by the reader, equal ones by the command
    pattern = r"landmarks_ts_\w+\.igs\.mha: (timestamps|Seq_Frame\d+_Timestamp is not a finite)"
    assert_contract(run_main(argv, capsys), before, work.root, pattern)


TABLES = ["csv_empty", "csv_header_only", "csv_text_cells", "csv_ragged", "csv_nan_time",
          "csv_binary", "csv_zero_quaternion", "csv_huge"]
TABLE_COMMANDS = {
    "info": ("info", "{table}", *TABLE_OPTIONS),
    "convert": ("convert", "{table}", "{out_file}.igs.mha", *TABLE_OPTIONS),
    "pivot": ("pivot", "{table}", "-o", "{out_file}.json", *TABLE_OPTIONS),
    "register-phantom": ("register-phantom", "{table}", "--phantom", "fcal-2.0", "-o",
                         "{out_file}.json", *TABLE_OPTIONS),
}


@pytest.mark.parametrize("table", TABLES)
@pytest.mark.parametrize("command", sorted(TABLE_COMMANDS))
def test_malformed_tracker_tables(command, table, work: Workspace, capsys):
    """info and convert keep a table whose rows are all invalid (each frame marked invalid,
    DESIGN.md); the calibrations refuse it, as they do an unreadable one."""
    argv = work.argv(TABLE_COMMANDS[command], table=str(work.input(table)))
    before = work.snapshot()
    outcome = run_main(argv, capsys)
    if command in ("info", "convert"):
        assert_ok_or_refused(outcome, before, work.root)
    else:
        assert_contract(outcome, before, work.root)


@pytest.mark.parametrize("points", ["points_text", "points_no_columns", "points_nan", "csv_binary",
                                    "csv_empty"])
def test_malformed_validation_points(points, work: Workspace, capsys):
    argv = work.argv(("validate", "{result}", "--points", "{points}"),
                     points=str(work.input(points)))
    before = work.snapshot()
    assert_contract(run_main(argv, capsys), before, work.root)


@pytest.mark.parametrize("cmm", ["cmm_one_point", "cmm_text", "cmm_inf", "csv_binary", "csv_empty"])
def test_malformed_cmm_points(cmm, work: Workspace, capsys):
    argv = [*work.argv(BASE["shape"]), "--cmm", str(work.input(cmm))]
    before = work.snapshot()
    assert_contract(run_main(argv, capsys), before, work.root)


SPECS = ["yaml_list", "yaml_scalar", "yaml_syntax", "yaml_python", "yaml_deep",
         "yaml_huge_number", "yaml_binary"]


@pytest.mark.parametrize("spec", SPECS)
@pytest.mark.parametrize("command", ["phantom", "simulate", "demo"])
def test_malformed_phantom_specs(command, spec, work: Workspace, capsys):
    path = str(work.input(spec))
    if command == "phantom":
        argv = work.argv(("phantom", "{spec}", "-o", "{out_file}.stl"), spec=path)
    else:
        argv = [*work.argv(BASE[command]), "--phantom", path]
    before = work.snapshot()
    assert_contract(run_main(argv, capsys), before, work.root)


SEGMENTATION_CASES = [
    ("nwire", "{small}", "--config", "{huge_opening}", "-o", "{out_file}.json"),
    ("temporal", "{small}", "--signal", "nwire", "--config", "{huge_opening}", "-o",
     "{out_file}.json"),
    ("validate", "{result}", "--capture", "{small}", "--config", "{huge_opening}"),
]


@pytest.mark.parametrize("template", SEGMENTATION_CASES, ids=lambda t: t[0])
def test_a_segmentation_value_out_of_range(template, work: Workspace, capsys):
    argv = work.argv(template)
    before = work.snapshot()
    pattern = r"Segmentation MorphologicalOpeningCircleRadiusMm=1e\+09 is out of range"
    assert_contract(run_main(argv, capsys), before, work.root, pattern)


def test_a_calibration_that_uses_no_frame_writes_nothing(work: Workspace, capsys):
    """--tracker-lag beyond the capture's 0.9 s: every frame loses its pose (was exit 0
    with NaN figures and a result JSON)."""
    argv = [*work.argv(BASE["nwire"]), "--tracker-lag", "4"]
    before = work.snapshot()
    assert_contract(run_main(argv, capsys), before, work.root, r"the fit used no frame")


EXPORT_CASES = [  # a result that cannot give the transform asked for, on the capture given
    (("export", "{result}", "-o", "{out_file}.h5", "--transform", "ImageToReference",
      "--capture", "{small}", "--frame", "12"), r"--frame 12 is out of range: .* has 12 frames"),
    (("export", "{truth}", "-o", "{out_file}.h5"), r"truth\.json: schema must be one of"),
    (("export", "{stylus}", "-o", "{out_file}.h5", "--transform", "ImageToProbe"),
     r"stylus\.json \(uscal\.pivot/1\) has no transform ImageToProbe"),
    (("export", "{result}", "-o", "{out_file}.nii"), r"must end in \.h5, \.tfm, \.txt"),
    (("convert", "{small}", "{out_file}.igs.mha", "--calibration", "{calibration}"),
     r"image_size is 240x200 px but the images of .* are 820x616 px"),
    (("convert", "{small}", "{out_file}.igs.mha", "--calibration", "{truth}"),
     r"truth\.json: schema must be 'uscal\.nwire/1'"),
]


@pytest.mark.parametrize(("template", "pattern"), EXPORT_CASES, ids=lambda t: str(t)[:40])
def test_export_and_calibrated_convert_refusals(template, pattern, work: Workspace, capsys):
    argv = work.argv(template)
    before = work.snapshot()
    assert_contract(run_main(argv, capsys), before, work.root, pattern)


def test_a_result_that_is_not_finite_is_refused_naming_the_field(work: Workspace, capsys,
                                                                 monkeypatch):
    import uscal.calib.stylus.pivot as pivot

    real = pivot.PivotCalibration.to_dict

    def with_nan(self):
        data = real(self)
        data["rms_mm"] = math.nan
        return data

    monkeypatch.setattr(pivot.PivotCalibration, "to_dict", with_nan)
    argv = work.argv(BASE["pivot"])
    before = work.snapshot()
    assert_contract(run_main(argv, capsys), before, work.root,
                    r"result\.json: rms_mm is nan, not a finite number")


cells = st.one_of(
    st.sampled_from(["", "nan", "inf", "-inf", "1e400", "0", "1", "-1", "0.5", "x", '"', "1,2"]),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.text(max_size=6),
)


@settings(max_examples=40, deadline=None, suppress_health_check=FIXTURE_OK)
@given(rows=st.lists(st.lists(cells, min_size=0, max_size=10), min_size=0, max_size=6),
       header=st.booleans())
def test_generated_tracker_tables(rows, header, work: Workspace, capsys):
    """Any table, with or without the right header: success or one error line."""
    lines = [",".join(row) for row in rows]
    if header:
        lines.insert(0, "timestamp,x,y,z,qw,qx,qy,qz")
    table = work.root / "in" / "generated.csv"
    table.write_text("\n".join(lines) + "\n", encoding="utf-8", errors="surrogatepass")
    before = work.snapshot()
    outcome = run_main(work.argv(("convert", str(table), "{out_file}.igs.mha", *TABLE_OPTIONS)),
                       capsys)
    assert_ok_or_refused(outcome, before, work.root)


values = st.recursive(
    st.one_of(st.none(), st.booleans(), st.floats(), st.integers(-(10**30), 10**30),
              st.text(max_size=8)),
    lambda children: st.one_of(st.lists(children, max_size=4),
                               st.dictionaries(st.text(max_size=8), children, max_size=4)),
    max_leaves=20,
)
spec_keys = st.sampled_from(["name", "style", "body", "walls", "patterns", "wires", "holes",
                             "landmarks", "size_mm", "spacing_mm"])


@settings(max_examples=40, deadline=None, suppress_health_check=FIXTURE_OK)
@given(spec=st.dictionaries(spec_keys, values, max_size=6))
def test_generated_phantom_specs(spec, work: Workspace, capsys):
    """Any YAML mapping with the spec's keys: one error line, nothing written."""
    path = work.root / "in" / "generated.yaml"
    path.write_text(yaml.safe_dump(spec), encoding="utf-8")
    before = work.snapshot()
    outcome = run_main(work.argv(("phantom", str(path), "-o", "{out_file}.stl")), capsys)
    assert_contract(outcome, before, work.root)
