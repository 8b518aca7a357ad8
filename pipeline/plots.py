"""Diagnostic pictures of a reduction: convergence (Jones 1969 Fig. 8), σ of the mean (Fig. 9),
reading residuals over the format."""
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .attitude import ANGLES  # noqa: E402
from .io import save_figure  # noqa: E402


def convergence(red, path):
    """Attitude corrections against iteration, every angle of every sequence (Jones' Fig. 8)."""
    h = red.attitude.history
    it = [x["iteration"] for x in h]
    corr = np.array([x["corrections_rad"] for x in h])     # (iters, n_seq, 3)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for s, name in enumerate(red.sequences):
        for k, ang in enumerate(ANGLES):
            if red.attitude.solved[s, k]:
                axes[0].plot(it, corr[:, s, k], marker="o", label=f"{name} {ang}")
                axes[1].semilogy(it, np.abs(corr[:, s, k]) + 1e-16, marker="o", label=f"{name} {ang}")
    axes[0].axhline(0, color="k", lw=0.5)
    axes[0].set(xlabel="iteration", ylabel="correction (rad)", title=f"{red.site.name}: attitude corrections")
    axes[1].set(xlabel="iteration", ylabel="|correction| (rad)", title="convergence")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def sigma_histogram(red, path):
    """Percent of features whose σ of the mean lies in (σ ± 5) m bins (Jones' Fig. 9)."""
    s = red.radii.sigma_mean_m
    sm = red.radii.sigma_sample_m
    top = np.nanmax(np.r_[s, sm])
    width = 10.0 if top > 100 else 2.0     # Jones' (σ ± 5) m bins when the spread is that wide
    edges = np.arange(-width / 2, max(50.0, top + width), width)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.hist(s, edges, weights=np.full(s.size, 100.0 / s.size), alpha=0.7, label="propagated (sigma_mean_m)")
    good = np.isfinite(sm)
    ax.hist(sm[good], edges, weights=np.full(good.sum(), 100.0 / s.size), histtype="step", lw=2,
            label="sample scatter / √m (Jones)")
    ax.axvline(45, color="k", ls="--", lw=1)
    ax.set(xlabel=f"standard deviation of the mean radius (m), bins of {width:g} m", ylabel="percent of features",
           title=f"{red.site.name}: {s.size} features")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def residuals(red, path):
    """Reprojection residuals of the readings over the format (µm), with their distribution."""
    obs, res = red.observations, red.residual_mm * 1e3
    w, h = red.site.camera.format_mm
    fig, axes = plt.subplots(1, 2, figsize=(11, 5))
    q = axes[0].quiver(obs.a_mm, obs.b_mm, res[:, 0], res[:, 1], np.hypot(res[:, 0], res[:, 1]),
                       angles="xy", scale_units="xy", scale=0.5, width=0.002, cmap="viridis")
    fig.colorbar(q, ax=axes[0], label="|residual| (µm)")
    axes[0].add_patch(plt.Rectangle((-w / 2, -h / 2), w, h, fill=False))
    axes[0].set(xlim=(-w / 2 - 2, w / 2 + 2), ylim=(-h / 2 - 2, h / 2 + 2), aspect="equal",
                xlabel="a (mm)", ylabel="b (mm, direction of flight)",
                title="reprojection residuals (arrows ×2000)")
    axes[1].hist(res.ravel(), 60, color="0.4")
    axes[1].set(xlabel="residual (µm)", ylabel="count",
                title=f"RMS {np.sqrt(np.mean(res ** 2)):.1f} µm; median σ {np.median(obs.sigma_mm) * 1e3:.1f} µm")
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)
