"""The CLI contract for every subcommand: bad input gives one line and exit 2, and no output.

For each subcommand of :func:`uscal.cli.build_parser` the cases below feed a missing
file, a text file named like a capture, a truncated copy of the real capture, a
malformed PLUS config or a malformed JSON file where the command reads one. Each must
end with exactly one stderr line ``uscal: error: ...`` (no traceback), exit code 2,
and leave no output file, not even a temporary one, in the output folder.
"""

from __future__ import annotations

import argparse
import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from uscal.cli import build_parser, main
from uscal.trackers.io import read_sequence, write_sequence


@dataclass(frozen=True)
class Case:
    """One bad invocation: ``argv`` with ``{name}`` placeholders for the input files."""

    id: str
    argv: tuple[str, ...]
    pattern: str  # what the one stderr line must mention


def _commands() -> set[str]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return set(sub.choices)


# Placeholders: {missing} {text_mha} {truncated} {truncated_header} {truncated_raw}
# {bad_xml} {bad_json} {bad_csv}, the valid {small} capture, {config} and {result}, and
# {out}: the stem of the output file or folder, inside a folder that must stay empty.
CASES: dict[str, list[Case]] = {
    "info": [
        Case("missing", ("info", "{missing}"), r"missing\.igs\.mha"),
        Case("text", ("info", "{text_mha}"), r"text\.igs\.mha"),
        Case("truncated", ("info", "{truncated}"), r"truncated\.igs\.mha"),
        Case("truncated-header", ("info", "{truncated_header}"), r"header\.igs\.mha"),
        Case("truncated-raw", ("info", "{truncated_raw}"), r"raw\.igs\.mha"),
        Case("csv", ("info", "{bad_csv}", "--quaternion-columns", "a,b,c,d",
                     "--quaternion-order", "wxyz"), r"bad\.csv"),
    ],
    "convert": [
        Case("missing", ("convert", "{missing}", "{out}.igs.mha"), r"missing\.igs\.mha"),
        Case("text", ("convert", "{text_mha}", "{out}.igs.nrrd"), r"text\.igs\.mha"),
        Case("truncated", ("convert", "{truncated}", "{out}.mhd"), r"truncated\.igs\.mha"),
        Case("truncated-raw", ("convert", "{truncated_raw}", "{out}.mha", "--frames", "0:2"),
             r"raw\.igs\.mha"),
        Case("output-under-a-file", ("convert", "{small}", "{bad_json}/out.igs.mha"),
             r"bad\.json: exists and is not a folder"),
        Case("csv", ("convert", "{bad_csv}", "{out}.igs.mha", "--quaternion-columns",
                     "a,b,c,d", "--quaternion-order", "wxyz"), r"bad\.csv"),
        Case("calibration-json", ("convert", "{small}", "{out}.igs.mha", "--calibration",
                                  "{bad_json}"), r"bad\.json"),
    ],
    "export": [
        Case("missing", ("export", "{missing}.json", "-o", "{out}.h5"), r"missing\.igs\.mha"),
        Case("truncated-json", ("export", "{bad_json}", "-o", "{out}.h5"), r"bad\.json"),
        Case("bad-xml", ("export", "{bad_xml}", "-o", "{out}.h5"), r"bad\.xml"),
        Case("suffix", ("export", "{result}", "-o", "{out}.mat"), r"must end in \.h5"),
        Case("text-capture", ("export", "{result}", "-o", "{out}.h5", "--transform",
                              "ImageToReference", "--capture", "{text_mha}", "--frame", "0"),
             r"text\.igs\.mha"),
        Case("frame", ("export", "{result}", "-o", "{out}.h5", "--transform", "ImageToReference",
                       "--capture", "{small}", "--frame", "3"), r"--frame 3 is out of range"),
        Case("no-such-transform", ("export", "{result}", "-o", "{out}.h5", "--transform",
                                   "ProbeToImage"), r"has no transform ProbeToImage"),
    ],
    "nwire": [
        Case("missing", ("nwire", "{missing}", "--config", "{config}", "-o", "{out}.json"),
             r"missing\.igs\.mha"),
        Case("text", ("nwire", "{text_mha}", "--config", "{config}", "-o", "{out}.json",
                      "--plus-xml", "{out}.xml", "--report", "{out}_report"),
             r"text\.igs\.mha"),
        Case("truncated", ("nwire", "{truncated}", "--config", "{config}", "-o", "{out}.json"),
             r"truncated\.igs\.mha"),
        Case("truncated-raw", ("nwire", "{truncated_raw}", "--config", "{config}", "-o",
                               "{out}.json"), r"raw\.igs\.mha"),
        Case("truncated-header", ("nwire", "{truncated_header}", "--config", "{config}", "-o",
                                  "{out}.json"), r"header\.igs\.mha"),
        Case("bad-config", ("nwire", "{truncated}", "--config", "{bad_xml}", "-o", "{out}.json"),
             r"bad\.xml"),
        Case("missing-config", ("nwire", "{truncated}", "--config", "{missing}.xml",
                                "-o", "{out}.json"), r"missing\.igs\.mha\.xml"),
        Case("bad-validation", ("nwire", "{text_mha}", "--config", "{config}",
                                "--validation", "{truncated}", "-o", "{out}.json"),
             r"\.igs\.mha"),
    ],
    "detect": [
        Case("missing", ("detect", "{missing}", "--config", "{config}", "-o", "{out}.json"),
             r"missing\.igs\.mha"),
        Case("text", ("detect", "{text_mha}", "--config", "{config}", "-o", "{out}.json"),
             r"text\.igs\.mha"),
        Case("truncated", ("detect", "{truncated}", "--config", "{config}", "-o", "{out}.json"),
             r"truncated\.igs\.mha"),
        Case("truncated-raw", ("detect", "{truncated_raw}", "--config", "{config}", "-o",
                               "{out}.json"), r"raw\.igs\.mha"),
        Case("bad-config", ("detect", "{small}", "--config", "{bad_xml}", "-o", "{out}.json"),
             r"bad\.xml"),
        Case("missing-config", ("detect", "{small}", "--config", "{missing}.xml",
                                "-o", "{out}.json"), r"missing\.igs\.mha\.xml"),
        Case("output-under-a-file", ("detect", "{small}", "--config", "{config}", "-o",
                                     "{bad_json}/dots.json"), r"bad\.json: exists and is not"),
    ],
    "validate": [
        Case("bad-result", ("validate", "{bad_json}", "--truth", "{bad_json}"), r"bad\.json"),
        Case("missing-result", ("validate", "{missing}.json", "--truth", "{bad_json}"),
             r"missing\.igs\.mha\.json"),
        Case("bad-truth", ("validate", "{result}", "--truth", "{bad_json}"), r"bad\.json"),
        Case("truncated-capture", ("validate", "{result}", "--capture", "{truncated}",
                                   "--config", "{config}"), r"truncated\.igs\.mha"),
        Case("bad-config", ("validate", "{result}", "--capture", "{truncated}",
                            "--config", "{bad_xml}"), r"bad\.xml"),
        Case("bad-points", ("validate", "{result}", "--points", "{bad_csv}"), r"bad\.csv"),
    ],
    "pivot": [
        Case("missing", ("pivot", "{missing}", "-o", "{out}.json"), r"missing\.igs\.mha"),
        Case("text", ("pivot", "{text_mha}", "-o", "{out}.json", "--plus-xml", "{out}.xml"),
             r"text\.igs\.mha"),
        Case("truncated", ("pivot", "{truncated}", "-o", "{out}.json"), r"truncated\.igs\.mha"),
        Case("csv", ("pivot", "{bad_csv}", "-o", "{out}.json", "--quaternion-columns",
                     "a,b,c,d", "--quaternion-order", "wxyz"), r"bad\.csv"),
    ],
    "register-phantom": [
        Case("missing", ("register-phantom", "{missing}", "--phantom", "fcal-2.0",
                         "-o", "{out}.json"), r"missing\.igs\.mha"),
        Case("truncated", ("register-phantom", "{truncated}", "--phantom", "fcal-2.0",
                           "-o", "{out}.json", "--plus-xml", "{out}.xml"),
             r"truncated\.igs\.mha"),
        Case("bad-config", ("register-phantom", "{truncated}", "--config", "{bad_xml}",
                            "-o", "{out}.json"), r"bad\.xml"),
        Case("bad-stylus", ("register-phantom", "{truncated}", "--phantom", "fcal-2.0",
                            "--stylus-calibration", "{bad_json}", "-o", "{out}.json"),
             r"bad\.json"),
        Case("unknown-phantom", ("register-phantom", "{truncated}", "--phantom", "fcal-9",
                                 "-o", "{out}.json"), r"fcal-9"),
    ],
    "simulate": [
        Case("bad-phantom", ("simulate", "nwire", "-o", "{out}", "--frames", "3",
                             "--phantom", "{bad_xml}"), r"bad\.xml"),
        Case("bad-chain", ("simulate", "nwire", "-o", "{out}", "--frames", "3",
                           "--chain-from", "{bad_json}"), r"bad\.json"),
        Case("output-under-a-file", ("simulate", "nwire", "-o", "{bad_json}/sim", "--frames",
                                     "3"), r"bad\.json/sim: cannot create the folder"),
        Case("missing-chain", ("simulate", "nwire", "-o", "{out}", "--frames", "3",
                               "--chain-from", "{missing}.json"), r"missing\.igs\.mha\.json"),
        Case("serve-missing", ("simulate", "serve", "--capture", "{missing}", "--port", "0"),
             r"missing\.igs\.mha"),
        Case("serve-text", ("simulate", "serve", "--capture", "{text_mha}", "--port", "0"),
             r"text\.igs\.mha"),
        Case("serve-truncated", ("simulate", "serve", "--capture", "{truncated}", "--port",
                                 "0"), r"truncated\.igs\.mha"),
        Case("serve-no-config", ("simulate", "serve", "--port", "0"), r"give -o DIR"),
    ],
    "live": [  # the config is read before connecting; nothing listens on port 9 here
        Case("missing-config", ("live", "--igtl", "127.0.0.1:9", "--config", "{missing}.xml",
                                "-o", "{out}.json"), r"missing\.igs\.mha\.xml"),
        Case("bad-config", ("live", "--igtl", "127.0.0.1:9", "--config", "{bad_xml}", "-o",
                            "{out}.json", "--capture", "{out}.igs.mha"), r"bad\.xml"),
        Case("unreachable", ("live", "--igtl", "127.0.0.1:9", "--config", "{config}", "-o",
                             "{out}.json", "--capture", "{out}.igs.mha"),
             r"cannot connect to the OpenIGTLink server 127\.0\.0\.1:9"),
    ],
    "demo": [
        Case("bad-phantom", ("demo", "-o", "{out}", "--frames", "3", "--phantom", "{bad_xml}"),
             r"bad\.xml"),
        Case("bad-chain", ("demo", "-o", "{out}", "--frames", "3", "--chain-from",
                           "{bad_json}"), r"bad\.json"),
    ],
    "phantom": [
        Case("bad-spec", ("phantom", "{bad_json}", "-o", "{out}.stl", "--definition",
                          "{out}.xml"), r"bad\.json"),
        Case("missing-spec", ("phantom", "{missing}.yaml", "-o", "{out}.stl"),
             r"missing\.igs\.mha\.yaml"),
    ],
    "temporal": [
        Case("missing", ("temporal", "{missing}", "-o", "{out}.json"), r"missing\.igs\.mha"),
        Case("text", ("temporal", "{text_mha}", "-o", "{out}.json", "--report", "{out}_report"),
             r"text\.igs\.mha"),
        Case("truncated", ("temporal", "{truncated}", "-o", "{out}.json"),
             r"truncated\.igs\.mha"),
        Case("truncated-tracker", ("temporal", "{text_mha}", "{truncated}", "-o",
                                   "{out}.json"), r"\.igs\.mha"),
        Case("bad-config", ("temporal", "{truncated}", "--signal", "nwire", "--config",
                            "{bad_xml}", "-o", "{out}.json"), r"bad\.xml"),
    ],
    "shape": [
        Case("missing", ("shape", "{missing}", "--calibration", "{result}", "-o", "{out}.csv"),
             r"missing\.igs\.mha"),
        Case("truncated", ("shape", "{truncated}", "--calibration", "{result}", "-o",
                           "{out}.csv", "--report", "{out}_report"), r"truncated\.igs\.mha"),
        Case("bad-calibration", ("shape", "{truncated}", "--calibration", "{bad_json}",
                                 "-o", "{out}.csv"), r"bad\.json"),
    ],
}


def test_every_subcommand_has_a_case_list():
    assert set(CASES) == _commands()


@pytest.fixture(scope="module")
def inputs(tmp_path_factory, real_capture_path, fcal20_config_path) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("contract_inputs")
    text = folder / "text.igs.mha"
    text.write_text("this is not a sequence file\n", encoding="utf-8")
    data = real_capture_path.read_bytes()
    truncated = folder / "truncated.igs.mha"
    truncated.write_bytes(data[: len(data) // 2])
    small = folder / "small.igs.mha"  # valid: 3 frames of the real capture
    write_sequence(read_sequence(real_capture_path).select_frames(slice(0, 3)), small)
    raw = folder / "raw.igs.mha"
    write_sequence(read_sequence(small), raw, compress=False)
    raw_data = raw.read_bytes()
    raw.write_bytes(raw_data[: len(raw_data) - 1000])
    header = folder / "header.igs.mha"
    header.write_bytes(data[:2000])
    bad_xml = folder / "bad.xml"
    bad_xml.write_text("<PlusConfiguration><DataCollection", encoding="utf-8")
    bad_json = folder / "bad.json"
    bad_json.write_text('{"schema": "uscal.nwire/1", "ImageToProbe": [[1, 0', encoding="utf-8")
    bad_csv = folder / "bad.csv"
    bad_csv.write_text("nothing,useful\n1,2\n", encoding="utf-8")
    result = folder / "result.json"
    i2p = np.eye(4)
    i2p[0, 0] = i2p[1, 1] = 0.08
    result.write_text(
        json.dumps({"schema": "uscal.nwire/1", "ImageToProbe": i2p.tolist()}), encoding="utf-8"
    )
    return {
        "missing": folder / "missing.igs.mha",
        "text_mha": text,
        "truncated": truncated,
        "truncated_header": header,
        "truncated_raw": raw,
        "small": small,
        "bad_xml": bad_xml,
        "bad_json": bad_json,
        "bad_csv": bad_csv,
        "config": fcal20_config_path,
        "result": result,
    }


def _all_cases():
    for command, cases in CASES.items():
        for case in cases:
            yield pytest.param(case, id=f"{command}-{case.id}")


@pytest.mark.parametrize("case", list(_all_cases()))
def test_bad_input_gives_one_line_exit_2_and_no_output(case, inputs, tmp_path, capsys):
    outdir = tmp_path / "out"
    outdir.mkdir()
    names = {k: str(v) for k, v in inputs.items()} | {"out": str(outdir / "result")}
    argv = [arg.format(**names) for arg in case.argv]
    code = main(argv)
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert code == 2, (code, err)
    assert err.count("\n") == 0, err
    assert err.startswith("uscal: error: "), err
    assert "Traceback" not in err
    assert re.search(case.pattern, err), err
    left = sorted(p.relative_to(outdir).as_posix() for p in outdir.rglob("*"))
    assert left == [], left
