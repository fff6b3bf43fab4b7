"""Scenarios, benchmarks, runners, figures and the ``prevlane`` command line."""
