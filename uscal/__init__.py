"""uscal: calibration of tracked freehand ultrasound.

Subpackages (dependencies point one way, ``trackers <- phantoms <- calib <- shape``):

- :mod:`uscal.trackers` -- tracked data in and out (PLUS sequence files, tracker
  exports), SE(3) maths, the named transform repository, pose interpolation;
- :mod:`uscal.phantoms` -- N-wire phantom geometry, built-in fCal 2.0 / 3.1,
  PLUS PhantomDefinition XML, CAD solids, simulated captures;
- :mod:`uscal.calib` -- N-fiducial detection, ImageToProbe calibration,
  temporal calibration, uncertainty, validation and reports;
- :mod:`uscal.shape` -- catheter centreline reconstruction from tracked sweeps.
"""

from importlib.metadata import PackageNotFoundError, version

from uscal._errors import UscalError

try:
    __version__ = version("uscal")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0"

__all__ = ["UscalError", "__version__"]
