"""N-fiducial detection, ImageToProbe calibration, temporal calibration,
uncertainty, metrics, validation and reports."""

__all__: list[str] = []
