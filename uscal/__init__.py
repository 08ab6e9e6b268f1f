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

from importlib.metadata import PackageNotFoundError, version

from uscal._errors import UscalError

try:
    __version__ = version("uscal")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0"

__all__ = ["UscalError", "__version__"]
