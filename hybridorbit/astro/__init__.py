"""Batch-first numpy astrodynamics kernels: constants, frames, elements, atmosphere, dynamics,
Lambert, maneuvers and conjunction assessment. SI units; no torch (a layering test checks)."""
