"""Simulation: the batched closed-loop engine and the toolkit plant plugins build on."""
