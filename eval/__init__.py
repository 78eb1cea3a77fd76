"""Evaluation, calibration, reproduction and benchmark CLIs."""
