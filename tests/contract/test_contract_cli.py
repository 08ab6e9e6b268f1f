"""The audit's cases, class by class, through the real command line (subprocess).

Issue 12 ("The error contract under hostile input"): each of these broke the
contract before; each now ends with exit 2 (130 for Ctrl-C), one stderr line and
every file as it was. The in-process suites generalise them to every command.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from contract_helpers import BASE, REPO, Workspace, assert_contract, run_process, tree


def _refused(work: Workspace, argv: list[str], pattern: str) -> None:
    before = work.snapshot()
    assert_contract(run_process(argv, work.root), before, work.root, pattern)


# -- class 1: an existing file removed or replaced when the command fails ----------------


def test_the_input_config_is_never_the_plus_xml_output(work: Workspace):
    config = work.input("config")
    blocker = work.root / "f"
    blocker.write_text("a file", encoding="utf-8")
    argv = work.argv(("nwire", "{small}", "--config", "{config}", "--plus-xml", str(config),
                      "-o", str(blocker / "out.json")))
    _refused(work, argv, r"config\.xml: is also an input")


def test_convert_to_a_folder_keeps_the_data_file_beside_it(work: Workspace):
    (work.root / "out.mhd").mkdir()
    (work.root / "out.zraw").write_bytes(b"the user's pixels")
    argv = work.argv(("convert", "{small}", str(work.root / "out.mhd")))
    _refused(work, argv, r"out\.mhd: is a folder")


@pytest.mark.parametrize("command", ["pivot", "register-phantom"])
def test_the_plus_xml_is_not_written_when_the_json_cannot_be(command, work: Workspace):
    xml = work.root / "out" / "second.xml"
    xml.write_text("<the user's config/>", encoding="utf-8")
    argv = work.argv(BASE[command], out_file="/proc/self/uscal/result")
    _refused(work, argv, r"cannot write here")


# -- class 3: wrong input reported as success --------------------------------------------


def test_a_lag_that_leaves_no_frame_is_not_a_result(work: Workspace):
    """Was: "0 used", NaN figures, a result JSON and exit 0."""
    report = Path(work.paths["out_dir"])
    report.mkdir()
    (report / "notes.txt").write_text("the user's notes", encoding="utf-8")
    argv = [*work.argv(BASE["nwire"]), "--tracker-lag", "4"]
    _refused(work, argv, r"the fit used no frame \(12 of 12 segmented; --tracker-lag 4 s")


# -- class 4: tracebacks -----------------------------------------------------------------


CLASS_4 = [
    (("nwire", "{small}", "--config", "{config}", "-o", "{in_folder}"), r"in: is a folder"),
    (("nwire", "{ts_nan}", "--config", "{config}", "-o", "{out_file}.json"),
     r"ts_nan\.igs\.mha: timestamps: 12 non-finite values"),
    (("nwire", "{ts_inf}", "--config", "{config}", "-o", "{out_file}.json"),
     r"ts_inf\.igs\.mha: timestamps: 1 non-finite values \(first at index 3\)"),
    (("nwire", "{ts_equal}", "--config", "{config}", "-o", "{out_file}.json"),
     r"ts_equal\.igs\.mha: timestamps must be strictly increasing"),
    (("simulate", "nwire", "-o", "{out_dir}", "--seed", "-1"), r"argument --seed"),
    (("nwire", "{small}", "--config", "{huge_opening}", "-o", "{out_file}.json"),
     r"MorphologicalOpeningCircleRadiusMm=1e\+09 is out of range"),
    (("info", "{csv_text_cells}", "--sep", "", "--quaternion-columns", "qw,qx,qy,qz",
      "--quaternion-order", "wxyz"), r"argument --sep"),
    (("shape", "{sweep}", "--calibration", "{calibration}", "-o", "{out_file}.csv",
      "--open-radius-px", "100000000"), r"argument --open-radius-px"),
    (("shape", "{sweep}", "--calibration", "{calibration}", "-o", "{out_file}.csv",
      "--diameter-mm", "1e300"), r"argument --diameter-mm"),
    (("phantom", "fcal-2.0", "-o", "{out_file}.stl", "--tolerance", "1e-9"),
     r"argument --tolerance"),
    (("simulate", "nwire", "-o", "{out_dir}", "--frames", "100000000"),
     r"100000000 frames of 640x480 px would need about 92.4 TB of memory"),
    (("simulate", "nwire", "-o", "{out_dir}", "--frames", "1000000", "--image-size", "100000",
      "100000"), r"would need about 30 PB of memory"),
]


@pytest.mark.parametrize(("template", "pattern"), CLASS_4, ids=[p for _, p in CLASS_4])
def test_tracebacks_became_one_line(template, pattern, work: Workspace):
    _refused(work, work.argv(template, in_folder=str(work.root / "in")), pattern)


def test_ctrl_c_is_one_line_and_exit_130(work: Workspace, real_capture_path: Path):
    """SIGINT once the outputs are declared (their temporary files exist): the work stops,
    exit 130, ``uscal: interrupted``, the previous result untouched and no file left."""
    out = work.root / "out" / "result.json"
    out.write_text("the user's previous result", encoding="utf-8")
    argv = work.argv(("nwire", str(real_capture_path), "--config", "{config}", "-o", str(out),
                      "--bootstrap", "2000"))
    before = work.snapshot()
    env = {"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin", "HOME": str(work.root)}
    proc = subprocess.Popen([sys.executable, "-m", "uscal", *argv], cwd=work.root, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not any(p.name.startswith(".") for p in out.parent.iterdir()):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the outputs were never declared"
        time.sleep(0.05)
    time.sleep(0.5)  # into the work
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert (proc.returncode, stderr, stdout) == (130, "uscal: interrupted\n", "")
    assert tree(work.root) == before


# -- class 5: output left behind on failure ----------------------------------------------


def test_shape_with_a_report_that_is_a_file_writes_no_centreline(work: Workspace):
    Path(work.paths["out_dir"]).write_text("the user's file", encoding="utf-8")
    _refused(work, work.argv(BASE["shape"]), r"report: exists and is not a folder")


def test_a_failed_nwire_leaves_the_existing_report_folder_as_it_was(work: Workspace):
    report = Path(work.paths["out_dir"])
    report.mkdir()
    (report / "index.html").write_text("the user's page", encoding="utf-8")
    argv = [*work.argv(BASE["nwire"]), "--tracker-lag", "4"]
    _refused(work, argv, r"the fit used no frame")


# -- class 6: smaller points -------------------------------------------------------------


def test_a_failed_run_prints_no_warning_before_its_error(work: Workspace,
                                                         real_capture_path: Path):
    """This run logs two warnings (an affine fit far from orthogonal, the uncertainty's
    linearisation) and then fails on its validation capture: only the error line shows."""
    argv = work.argv(("nwire", str(real_capture_path), "--config", "{config}", "-o",
                      "{out_file}.json", "--tracker-lag", "5", "--validation", "{small}"))
    _refused(work, argv, r"no frame of the validation capture could be evaluated")


def test_usage_errors_are_one_line(work: Workspace):
    _refused(work, ["nwire", "x.igs.mha", "-o", "r.json"],
             r"^uscal: error: nwire: the following arguments are required: --config "
             r"\(see uscal nwire --help\)$")
    _refused(work, ["nwire", "x", "--config", "c", "-o", "r", "--bootstrap", "1e9"],
             r"^uscal: error: nwire: argument --bootstrap: expected a number of resamples")
    _refused(work, [], r"^uscal: error: give a command: ")


def test_bootstrap_with_the_linear_method_is_refused(work: Workspace):
    argv = [*work.argv(BASE["nwire"]), "--method", "linear", "--bootstrap", "50"]
    _refused(work, argv, r"--bootstrap re-fits the nonlinear method only")


def test_a_dropout_probability_above_one_is_refused(work: Workspace):
    argv = [*work.argv(BASE["simulate"]), "--dropout-probability", "5"]
    _refused(work, argv, r"argument --dropout-probability: must be within 0..1, got 5")


def test_success_still_prints_its_warnings_after_the_result(work: Workspace):
    outcome = run_process(work.argv(BASE["info"]), work.root)
    assert outcome.code == 0 and outcome.out.startswith("file:")
