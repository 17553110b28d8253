"""Sensor models and the orbital unscented Kalman filter (filterpy)."""
