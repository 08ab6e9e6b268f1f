"""Fixtures of the error-contract suite: valid inputs for every command, hostile variants, checks.

Every case runs a command in a work folder that holds its inputs (copies) and any
file the case wants to exist before the run, hashes that folder before and after,
and asserts the contract (docs/errors.md): exit code 2, exactly one stderr line
starting ``uscal: error:``, no traceback, every file that existed byte-identical
and no new file. ``BASE`` gives, per command, an invocation that reads valid
inputs, so that a hostile value in one place is the only thing wrong.
"""

from __future__ import annotations

import hashlib
import json
import re
import shutil
import subprocess
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from uscal.cli import main

REPO = Path(__file__).resolve().parents[2]

# Per command: argv with {name} placeholders for the inputs below and {out_*} for outputs.
BASE: dict[str, tuple[str, ...]] = {
    "info": ("info", "{small}"),
    "convert": ("convert", "{small}", "{out_file}.igs.mha"),
    "export": ("export", "{result}", "-o", "{out_file}.h5"),
    "nwire": ("nwire", "{small}", "--config", "{config}", "-o", "{out_file}.json",
              "--plus-xml", "{out_file2}.xml", "--report", "{out_dir}"),
    "detect": ("detect", "{small}", "--config", "{config}", "-o", "{out_file}.json"),
    "validate": ("validate", "{result}", "--truth", "{truth}"),
    "pivot": ("pivot", "{pivot}", "-o", "{out_file}.json", "--plus-xml", "{out_file2}.xml"),
    "register-phantom": ("register-phantom", "{landmarks}", "--phantom", "fcal-2.0",
                         "--stylus-calibration", "{stylus}", "-o", "{out_file}.json",
                         "--plus-xml", "{out_file2}.xml"),
    "simulate": ("simulate", "nwire", "-o", "{out_dir}", "--frames", "4", "--image-size",
                 "400", "300", "--spacing", "0.16", "0.15"),
    "demo": ("demo", "-o", "{out_dir}", "--frames", "12", "--image-size", "400", "300",
             "--spacing", "0.16", "0.15", "--no-report"),
    "temporal": ("temporal", "{video}", "{tracker}", "--bootstrap", "20", "-o",
                 "{out_file}.json", "--report", "{out_dir}"),
    "shape": ("shape", "{sweep}", "--calibration", "{calibration}", "-o", "{out_file}.csv",
              "--report", "{out_dir}"),
    "phantom": ("phantom", "fcal-2.0", "-o", "{out_file}.stl", "--definition",
                "{out_file2}.xml", "--parts", "{out_dir}"),
    # nothing listens on port 9 (discard) here: the run's work needs a server
    "live": ("live", "--igtl", "127.0.0.1:9", "--config", "{config}", "-o", "{out_file}.json",
             "--capture", "{out_file2}.igs.mha", "--connect-timeout", "2"),
    "simulate serve": ("simulate", "serve", "--capture", "{small}", "--port", "0",
                       "--wait-seconds", "0.5"),
}
"""Keys are command words; a kind of ``simulate`` other than ``nwire`` has its own key."""

NEEDS_A_PEER = {"live", "simulate serve"}
"""Commands whose work needs the other end of an OpenIGTLink connection (tests/calib/test_live.py
runs them against each other)."""


def tree(folder: Path) -> dict[str, str]:
    """Every file, link and folder under ``folder``: relative path -> sha256 / "dir" / "link"."""
    out = {}
    for path in sorted(folder.rglob("*")):
        rel = path.relative_to(folder).as_posix()
        if path.is_symlink():
            out[rel] = f"link:{path.readlink()}"
        elif path.is_dir():
            out[rel] = "dir"
        else:
            out[rel] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out


@dataclass(frozen=True)
class Outcome:
    code: int | None
    out: str
    err: str


def run_main(argv: Sequence[str], capsys: pytest.CaptureFixture[str]) -> Outcome:
    """``uscal argv`` in-process; a usage error's SystemExit becomes its code."""
    capsys.readouterr()
    try:
        code = main(list(argv))
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 2
    captured = capsys.readouterr()
    return Outcome(code, captured.out, captured.err)


def run_process(argv: Sequence[str], cwd: Path, **kwargs) -> Outcome:
    """``python -m uscal argv`` in a subprocess (the repository first on the path)."""
    env = {"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin", "HOME": str(cwd)}
    proc = subprocess.run(
        [sys.executable, "-m", "uscal", *argv], cwd=cwd, env=env, capture_output=True,
        text=True, timeout=300, **kwargs,
    )
    return Outcome(proc.returncode, proc.stdout, proc.stderr)


def assert_contract(outcome: Outcome, before: dict[str, str], folder: Path,
                    pattern: str | None = None) -> None:
    """Exit 2, one ``uscal: error:`` line, no traceback, nothing printed, the folder unchanged."""
    err = outcome.err
    assert "Traceback" not in err, err
    assert outcome.code == 2, (outcome.code, err)
    assert err.endswith("\n") and err.count("\n") == 1, err
    assert err.startswith("uscal: error: "), err
    assert outcome.out == "", outcome.out  # a failed run prints nothing on stdout either
    if pattern is not None:
        assert re.search(pattern, err), (pattern, err)
    assert tree(folder) == before


class Workspace:
    """A work folder with copies of the inputs; ``argv`` fills the placeholders."""

    def __init__(self, root: Path, inputs: dict[str, Path]) -> None:
        self.root = root
        self.inputs = inputs
        (root / "in").mkdir(exist_ok=True)
        out = root / "out"
        out.mkdir(exist_ok=True)
        self.paths = {"missing": str(root / "in" / "missing.igs.mha"),
                      "out_file": str(out / "result"), "out_file2": str(out / "second"),
                      "out_dir": str(out / "report")}

    def input(self, name: str) -> Path:
        """The work folder's copy of input ``name`` (copied on first use)."""
        source = self.inputs[name]
        target = self.root / "in" / source.name
        if not target.exists():
            shutil.copyfile(source, target)
        return target

    def argv(self, template: Sequence[str], **extra: str) -> list[str]:
        """``template`` with its placeholders filled (inputs copied into the work folder)."""
        names = dict(self.paths) | extra
        for arg in template:
            for name in re.findall(r"{(\w+)}", arg):
                if name not in names:
                    names[name] = str(self.input(name))
        return [arg.format(**names) for arg in template]

    def snapshot(self) -> dict[str, str]:
        return tree(self.root)


def _with_timestamps(source: Path, target: Path, fn: Callable[[int, bytes], bytes]) -> Path:
    data = source.read_bytes()
    pattern = re.compile(rb"(Seq_Frame(\d+)_Timestamp = )([^\n]*)")
    target.write_bytes(pattern.sub(lambda m: m.group(1) + fn(int(m.group(2)), m.group(3)), data))
    return target


@pytest.fixture(scope="session")
def inputs(tmp_path_factory, real_capture_path: Path, fcal20_config_path: Path) -> dict[str, Path]:
    """Valid inputs of every command (small, simulated or cut from the real capture)."""
    from uscal.phantoms.builtin import builtin_phantom
    from uscal.shape.cmm import thesis_cmm_points
    from uscal.simulate.catheter import simulate_tracked_sweep
    from uscal.simulate.stylus import simulate_landmark_recording, simulate_pivot_recording
    from uscal.simulate.water_tank import simulate_line_recording
    from uscal.trackers.io import read_sequence, write_sequence

    folder = tmp_path_factory.mktemp("contract_valid")
    small = folder / "small.igs.mha"
    write_sequence(read_sequence(real_capture_path).select_frames(slice(0, 12)), small,
                   compress=False)
    config = folder / "config.xml"
    shutil.copyfile(fcal20_config_path, config)
    pivot = folder / "pivot.igs.mha"
    write_sequence(simulate_pivot_recording(swing_deg=45.0, duration_s=8.0, seed=7).sequence,
                   pivot)
    landmark = simulate_landmark_recording(
        builtin_phantom("fcal-2.0").definition, order=["#7", "#2", "#5", "#1"], dwell_s=3.0,
        swing_deg=40.0, seed=21,
    )
    landmarks = folder / "landmarks.igs.mha"
    write_sequence(landmark.sequence, landmarks)
    from uscal.calib.stylus.pivot import stylus_tip_to_stylus

    stylus = folder / "stylus.json"
    stylus.write_text(json.dumps({
        "schema": "uscal.pivot/1", "error_mm": 0.3, "tip_sd_mm": [0.2, 0.2, 0.2],
        "StylusTipToStylus": stylus_tip_to_stylus(landmark.tip_mm).tolist(),
    }), encoding="utf-8")
    line = simulate_line_recording(tracker_lag_s=0.05, duration_s=12.0, seed=5)
    video, tracker = folder / "video.igs.mha", folder / "tracker.igs.mha"
    write_sequence(line.video, video)
    write_sequence(line.tracker, tracker)
    sweep_sim = simulate_tracked_sweep(
        n_frames=30, image_size=(240, 200), spacing_mm_per_px=0.2, seed=11,
        centreline_mm=thesis_cmm_points("curvy")[:4],
    )
    sweep, calibration = folder / "sweep.igs.mha", folder / "calibration.json"
    write_sequence(sweep_sim.sequence, sweep)
    calibration.write_text(json.dumps(sweep_sim.truth.calibration_dict()), encoding="utf-8")
    i2p = np.diag([0.08, 0.075, 1.0, 1.0])
    result, truth = folder / "result.json", folder / "truth.json"
    result.write_text(json.dumps({"schema": "uscal.nwire/1", "ImageToProbe": i2p.tolist()}),
                      encoding="utf-8")
    truth.write_text(json.dumps({
        "schema": "uscal.truth/1", "ImageToProbe": i2p.tolist(), "image_size": [820, 616],
        "spacing_mm_per_px": [0.08, 0.075], "PhantomToReference": np.eye(4).tolist(),
        "tracker_lag_s": 0.0,
    }), encoding="utf-8")
    return {
        "small": small, "config": config, "pivot": pivot, "landmarks": landmarks,
        "stylus": stylus, "video": video, "tracker": tracker, "sweep": sweep,
        "calibration": calibration, "result": result, "truth": truth,
        **_hostile_inputs(folder, small, config, landmarks),
    }


TIMESTAMPS: dict[str, Callable[[int, bytes], bytes]] = {
    "ts_nan": lambda i, t: b"nan",
    "ts_inf": lambda i, t: b"inf" if i == 3 else t,
    "ts_equal": lambda i, t: b"5.0",
}


def _hostile_inputs(folder: Path, small: Path, config: Path, landmarks: Path) -> dict[str, Path]:
    """Inputs with one thing wrong: timestamps, a Segmentation value, a CSV, a YAML spec."""
    bad = folder / "bad"
    bad.mkdir()
    out = {}
    for name, change in TIMESTAMPS.items():
        out[name] = _with_timestamps(small, bad / f"{name}.igs.mha", change)
        out[f"landmarks_{name}"] = _with_timestamps(
            landmarks, bad / f"landmarks_{name}.igs.mha", change
        )
    text = config.read_text(encoding="utf-8")
    huge = bad / "huge_opening.xml"
    huge.write_text(re.sub(r'MorphologicalOpeningCircleRadiusMm="[^"]*"',
                           'MorphologicalOpeningCircleRadiusMm="1e9"', text), encoding="utf-8")
    out["huge_opening"] = huge
    tables = {
        "csv_empty": "",
        "csv_header_only": "timestamp,x,y,z,qw,qx,qy,qz\n",
        "csv_text_cells": "timestamp,x,y,z,qw,qx,qy,qz\n0,a,b,c,1,0,0,0\n0.1,d,e,f,1,0,0,0\n",
        "csv_ragged": "timestamp,x,y,z,qw,qx,qy,qz\n0,1,2\n0.1,1,2,3,1,0,0,0,9,9\n",
        "csv_nan_time": "timestamp,x,y,z,qw,qx,qy,qz\nnan,1,2,3,1,0,0,0\nnan,1,2,3,1,0,0,0\n",
        "csv_binary": "\x00\x01\x02\xff",
        "csv_zero_quaternion": "timestamp,x,y,z,qw,qx,qy,qz\n0,1,2,3,0,0,0,0\n0.1,1,2,3,0,0,0,0\n",
        "csv_huge": "timestamp,x,y,z,qw,qx,qy,qz\n0,1e308,1e308,1e308,1,0,0,0\n1,inf,2,3,1,0,0,0\n",
    }
    for name, content in tables.items():
        path = bad / f"{name}.csv"
        path.write_bytes(content.encode("latin-1"))
        out[name] = path
    columns = "u_px,v_px,x_mm,y_mm,z_mm,tx_mm,ty_mm,tz_mm,qw,qx,qy,qz\n"
    points = {
        "points_text": columns + "a,b,c,d,e,f,g,h,i,j,k,l\n",
        "points_no_columns": "a,b\n1,2\n",
        "points_nan": columns + "nan,1,2,3,4,5,6,7,1,0,0,0\n",
        "cmm_one_point": "1,2,3\n",
        "cmm_text": "x,y,z\na,b,c\nd,e,f\n",
        "cmm_inf": "1,2,3\ninf,2,3\n4,5,6\n",
    }
    for name, content in points.items():
        path = bad / f"{name}.csv"
        path.write_text(content, encoding="utf-8")
        out[name] = path
    specs = {
        "yaml_list": "- 1\n- 2\n",
        "yaml_scalar": "42\n",
        "yaml_syntax": "name: [unclosed\n",
        "yaml_python": "!!python/object/apply:os.system ['true']\n",
        "yaml_deep": "a: " + "[" * 5000 + "]" * 5000 + "\n",
        "yaml_huge_number": "name: x\nbody: {size_mm: [1e400, 40, 40]}\n",
        "yaml_binary": "\xff\xfe\x00name",
    }
    for name, content in specs.items():
        path = bad / f"{name}.yaml"
        path.write_bytes(content.encode("latin-1"))
        out[name] = path
    return out


@pytest.fixture
def work(tmp_path: Path, inputs: dict[str, Path]) -> Workspace:
    return Workspace(tmp_path, inputs)
