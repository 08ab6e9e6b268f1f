"""Catheter cross-section tracking (KF / AKF / PF) and centreline reconstruction
through the calibrated chain, validated against CMM points."""

__all__: list[str] = []
