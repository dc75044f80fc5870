"""Env-step counts as people write them (1M, 475k, 2.5M): table names, row labels and t_env axis ticks."""

from __future__ import annotations


def format_steps(t: int) -> str:
    """1000000 -> '1M', 2500000 -> '2.5M', 500000 -> '500k', 1234 -> '1234'. A run's last test lands a few
    hundred steps past its t_max (rounds end whole), so large values are rounded to 3 digits (1000349 -> '1M',
    475403 -> '475k'); the CSVs keep the exact t_env."""
    if t >= 1_000_000 or (t >= 10_000 and float(f"{t / 1_000:.3g}") >= 1_000):  # 999,600 rounds to 1M, not 1000k
        return f"{float(f'{t / 1_000_000:.3g}'):g}M"
    if t >= 10_000:
        return f"{float(f'{t / 1_000:.3g}'):g}k"
    if t >= 1_000 and t % 1_000 == 0:
        return f"{t // 1_000}k"
    return str(t)


def format_span(low: int, high: int) -> str:
    """'1M' for runs that all ended near 1M (1000030 and 1000349), '100k-1M' for runs of different lengths."""
    a, b = format_steps(low), format_steps(high)
    return a if a == b else f"{a}-{b}"


def step_tick(value: float, _position: object = None) -> str:
    """A matplotlib tick label for a t_env axis (FuncFormatter): 0, 200k, 1M, 1.5M, exact (ticks are round
    numbers; rounding would repeat labels on a narrow axis, 1.01M and 1.015M)."""
    if value < 0:
        return ""
    for scale, unit in ((1_000_000, "M"), (1_000, "k")):
        if value >= scale:
            return f"{value / scale:.6g}{unit}"
    return f"{value:.6g}"
