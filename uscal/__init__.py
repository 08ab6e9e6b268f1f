"""uscal: calibration of tracked freehand ultrasound.

Subpackages (dependencies point one way, ``trackers <- phantoms <- calib <- shape``):

- :mod:`uscal.trackers` -- tracked data in and out (PLUS sequence files, tracker
  exports), SE(3) maths, the named transform repository, pose interpolation;
- :mod:`uscal.phantoms` -- N-wire phantom geometry, built-in fCal 2.0 / 3.1,
  PLUS PhantomDefinition XML, CAD solids;
- :mod:`uscal.calib` -- by workflow: N-wire ImageToProbe (detection, estimators,
  uncertainty), stylus pivot and phantom registration, temporal calibration;
  validation;
- :mod:`uscal.shape` -- catheter centreline reconstruction from tracked sweeps;
- :mod:`uscal.simulate` -- every simulator with known truth (over the packages above).
"""

from uscal._errors import UscalError

# the one place the version is written (pyproject.toml reads it: [tool.setuptools.dynamic]);
# a literal rather than importlib.metadata, whose lookup costs every command ~20 ms and
# 2 MB of start-up (csv, email, zipfile and a scan of site-packages)
__version__ = "0.1.0"

__all__ = ["UscalError", "__version__"]
