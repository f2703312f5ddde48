"""Evaluation: the cylinder protocol (in-plane), the sphere score (hemisphere), metrics, replay and benchmarks."""
