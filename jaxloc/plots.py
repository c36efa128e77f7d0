"""Figures from saved results (placeholder until the plotting module lands)."""


def plot_sweep(name, folder):
    return []
