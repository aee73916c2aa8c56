"""soft-arm: the `soft-arm` command, the in-process closed loop, metrics, figures, launcher, report.

Imports nothing at package level, so `soft-arm --help` and the library modules stay light.
"""
__version__ = "0.1.0"
