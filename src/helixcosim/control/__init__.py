"""Closed-loop control: controller units (python-control systems run as co-simulation units), their
design and linearisation, the estimator, MPC, reference paths and path metrics, the closed-loop study."""
