"""Every simulator with known truth, one module per kind of recording.

- :mod:`uscal.simulate.nwire`: tracked N-wire captures and their PLUS files;
  built on :mod:`uscal.simulate.nwire_geometry` (truth chain, tracker noise,
  lag, exact dots; its options shared with ``uscal simulate nwire``),
  :mod:`uscal.simulate.trajectory`
  (freehand motion of the image plane, wire crossings) and
  :mod:`uscal.simulate.bmode` (B-mode rendering, linear or convex probe);
- :mod:`uscal.simulate.stylus`: stylus pivoting and landmark-touch recordings;
- :mod:`uscal.simulate.water_tank`: water-tank line recordings with a known
  tracker-to-video lag;
- :mod:`uscal.simulate.catheter`: the thesis's synthetic catheters and tracked
  transverse sweeps over a 3D catheter.

Dependencies point one way: these modules import the geometry and tracked-data
code they need (:mod:`uscal.trackers`, :mod:`uscal.phantoms`, :mod:`uscal.shape`),
and no library module outside this package imports from it (the ``uscal``
commands aside). Importing this package imports none of its submodules (no
cv2 or scipy): import the one you use, e.g.
``from uscal.simulate.nwire import simulate_nwire_capture``.
"""

__all__ = [
    "bmode",
    "catheter",
    "nwire",
    "nwire_geometry",
    "stylus",
    "trajectory",
    "water_tank",
]
