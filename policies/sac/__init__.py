"""Soft Actor-Critic agent: attention + residual networks, replay, curriculum."""
