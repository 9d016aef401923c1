"""lpvff: kernel-based identification of LPV feedforward for motion systems."""

__version__ = "0.1.0"
