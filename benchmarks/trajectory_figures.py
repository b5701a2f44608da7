"""Figures of docs/trajectories.md that explain the mechanics (hand-built mixtures).

    .venv/bin/python benchmarks/trajectory_figures.py

Writes docs/figures/trajectories_mechanics.png: (a) two crossing elongated Gaussians whose
density has three modes, (b, c) an abrupt weight swap between two lanes tracked without and
with the lateral gate, (d) a lane split with McCann sub-step interpolation (covariance
ellipses at 1 sigma every quarter step).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from trajectory_comparison import save_figure

from sammp_ext.trajectories import interpolate, track_modes
from sammp_ext.trajectories.modes import ModeParams, find_modes, log_density

LANE, STEP = 3.7, 5.0


def lanes(x: np.ndarray, w: np.ndarray, sx: float = 0.4, sy: float = 1.0) -> np.ndarray:
    """(T, M, 6) mixture at lateral positions x (T, M) moving STEP per step, weights w."""
    t_len, m = x.shape
    y = STEP * np.arange(t_len)[:, None] * np.ones(m)
    full = np.full_like(x, 1.0)
    return np.stack([x, y, sx * full, sy * full, 0 * full, w], axis=-1)


def panel_modes(ax: plt.Axes) -> None:
    means = np.array([[0.0, 0.0], [1.5, 1.5]])
    covs = np.array([[4.0, 0.0, 0.05], [0.05, 0.0, 4.0]])
    w = np.array([0.5, 0.5])
    xs, ys = np.linspace(-3, 4.5, 300), np.linspace(-3, 4.5, 300)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    logp = log_density(np.stack([gx.ravel(), gy.ravel()], 1), means, covs, w).reshape(gx.shape)
    ax.contour(gx, gy, np.exp(logp), levels=12, linewidths=0.6, cmap="Greys")
    ax.scatter(means[:, 0], means[:, 1], marker="x", c="k", s=25, label="component means")
    for pair, size, label in (
        (False, 160, "modes, seeds: means"),
        (True, 50, "modes, + pair seeds"),
    ):
        ms = find_modes(means[None], covs[None], w[None], ModeParams(pair_seeds=pair))
        p = ms.positions[0][ms.valid[0]]
        ax.scatter(p[:, 0], p[:, 1], s=size, facecolors="none", edgecolors="C1" if pair else "C0",
                   label=f"{label} ({len(p)})")  # fmt: skip
    ax.set_title("(a) 2 components, 3 modes", fontsize=8)
    ax.legend(fontsize=6, loc="upper left")
    ax.set_aspect("equal")


def panel_swap(ax: plt.Axes, gate: float | None, title: str) -> None:
    t_len = 25
    x = np.tile([0.0, LANE], (t_len, 1))
    wa = np.where(np.arange(t_len) < 12, 0.9, 0.1)
    mix = lanes(x, np.stack([wa, 1 - wa], 1))
    ax.scatter(mix[..., 0].ravel(), mix[..., 1].ravel(), s=60 * mix[..., 5].ravel(), c="0.6", lw=0)
    tr = track_modes(mix, gate_lateral=gate)
    for k in range(len(tr)):
        ax.plot(tr.positions[k, :, 0], tr.positions[k, :, 1], lw=1 + 3 * tr.probability[k],
                label=f"p = {tr.probability[k]:.1f}")  # fmt: skip
    ax.axhline(STEP * 11.5, c="r", lw=0.5, ls=":")
    ax.set_xlim(-2, LANE + 2)
    ax.set_title(title, fontsize=8)
    ax.legend(fontsize=6, loc="lower right")


def panel_split(ax: plt.Axes) -> None:
    t_len, split = 12, 3
    drift = np.clip(np.arange(t_len) - split, 0, None) * 0.6
    x = np.stack([np.zeros(t_len), -np.minimum(drift, LANE)], axis=1)
    mix = lanes(x, np.tile([0.65, 0.35], (t_len, 1)), sx=0.3, sy=0.8)
    tr = track_modes(mix)
    times = np.arange(0, t_len - 1 + 1e-9, 0.25)
    pos, cov = interpolate(tr, times)
    angle = np.linspace(0, 2 * np.pi, 40)
    circle = np.stack([np.cos(angle), np.sin(angle)])
    for k in range(len(tr)):
        line = ax.plot(tr.positions[k, :, 0], tr.positions[k, :, 1], "o-", ms=3,
                       label=f"p = {tr.probability[k]:.2f}")[0]  # fmt: skip
        for j in range(len(times)):
            ell = np.linalg.cholesky(cov[k, j]) @ circle
            ax.plot(pos[k, j, 0] + ell[0], pos[k, j, 1] + ell[1], c=line.get_color(), lw=0.3)
    ax.set_title("(d) split, McCann sub-steps (1 sigma)", fontsize=8)
    ax.legend(fontsize=6, loc="lower right")
    ax.set_xlim(-6, 2)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/figures/trajectories_mechanics.png"))
    args = parser.parse_args(argv)
    fig, axes = plt.subplots(1, 4, figsize=(13, 4.2))
    panel_modes(axes[0])
    panel_swap(axes[1], None, "(b) abrupt weight swap, no gate")
    panel_swap(axes[2], 1.5, "(c) the same, lateral gate 1.5 m")
    panel_split(axes[3])
    for ax in axes:
        ax.tick_params(labelsize=6)
        ax.set_xlabel("x [m]", fontsize=7)
    axes[0].set_ylabel("y [m]", fontsize=7)
    fig.tight_layout()
    save_figure(fig, args.out)
    print(f"figure: {args.out}")


if __name__ == "__main__":
    main()
