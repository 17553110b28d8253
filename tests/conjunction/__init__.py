"""Tests of hybridorbit.conjunction methods."""
