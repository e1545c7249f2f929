"""Speed benchmarks of cybercarpet against baselines timed in the same run.

Run ``python -m benchmarks.run`` from the repository root (see ``README.md``).
"""
