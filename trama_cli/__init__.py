"""trama: an experiment suite for TRAMA (Trajectory-Class-Aware Multi-Agent RL, ICLR 2025)."""

__version__ = "0.1.0"
