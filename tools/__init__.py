"""Benchmarks, evaluation-set generators and maintenance commands."""
