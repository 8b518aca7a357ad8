"""Diagnostic pictures of a reduction: convergence (Jones 1969 Fig. 8), σ of the mean (Fig. 9),
reading residuals over the format."""
import numpy as np

from pipeline.geometry.camera import JONES_ANGLES
from matplotlib.ticker import MaxNLocator

from contour.figures import plt, save_figure

#: Jones' Fig. 9 bound: the share of features whose σ of the mean radius is below 45 m.
JONES_SIGMA_BOUND_M = 45.0


def convergence(red, path):
    """Attitude corrections against iteration, every angle of every sequence (Jones' Fig. 8)."""
    h = red.attitude.history
    it = [x["iteration"] for x in h]
    corr = np.array([x["corrections_rad"] for x in h])     # (iters, n_seq, 3)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for s, name in enumerate(red.sequences):
        for k, ang in enumerate(JONES_ANGLES):
            if red.attitude.solved[s, k]:
                axes[0].plot(it, corr[:, s, k], marker="o", label=f"{name} {ang}")
                axes[1].semilogy(it, np.abs(corr[:, s, k]) + 1e-16, marker="o", label=f"{name} {ang}")
    axes[0].axhline(0, color="k", lw=0.5)
    axes[0].set(xlabel="iteration", ylabel="correction (rad)", title=f"{red.site.name}: attitude corrections")
    axes[1].set(xlabel="iteration", ylabel="|correction| (rad)", title="convergence")
    axes[0].legend(fontsize=8)
    for ax in axes:
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))     # iterations are whole numbers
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
    fig, ax = plt.subplots(figsize=(8, 6))
    ax.hist(s, edges, weights=np.full(s.size, 100.0 / s.size), alpha=0.7,
            label="propagated from the error model (features.csv sigma_mean_m)")
    good = np.isfinite(sm)
    ax.hist(sm[good], edges, weights=np.full(good.sum(), 100.0 / s.size), histtype="step", lw=2,
            label="Jones' estimate: scatter of the feature's radii over its m photographs / √m "
                  "(sigma_sample_m)")
    ax.axvline(JONES_SIGMA_BOUND_M, color="k", ls="--", lw=1,
               label=f"{JONES_SIGMA_BOUND_M:.0f} m: Jones' Fig. 9 bound "
                     f"({100 * np.mean(s < JONES_SIGMA_BOUND_M):.0f} % of features below it)")
    ax.set(xlabel=f"σ of a feature's mean radius (m), bins of {width:g} m", ylabel="percent of features",
           title=f"{red.site.name}: σ of the mean radius of {s.size} features (Jones 1969 Fig. 9)")
    ax.title.set_fontsize(10)
    # below the axes: inside it would cover bars wherever they fall
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.13), frameon=False)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def residuals(red, path, bins=(5, 6)):
    """Reprojection residuals of the readings over the format, binned, with their distribution.

    Left: the mean residual vector of the readings in each cell of a ``bins`` grid over the format
    (arrows scaled so that the key arrow's length is stated), coloured by the cell's RMS; right:
    the distribution of the residual components against the readings' stated σ.
    """
    obs, res = red.observations, red.residual_mm * 1e3
    w, h = red.site.camera.format_mm
    fig, axes = plt.subplots(1, 2, figsize=(12, 5.5), gridspec_kw={"width_ratios": [1.1, 1]})
    ex, ey = np.linspace(-w / 2, w / 2, bins[0] + 1), np.linspace(-h / 2, h / 2, bins[1] + 1)
    ix = np.clip(np.digitize(obs.a_mm, ex) - 1, 0, bins[0] - 1)
    iy = np.clip(np.digitize(obs.b_mm, ey) - 1, 0, bins[1] - 1)
    cell = ix * bins[1] + iy
    n = np.bincount(cell, minlength=bins[0] * bins[1])
    mean = np.stack([np.bincount(cell, res[:, k], bins[0] * bins[1]) for k in range(2)], 1) / np.maximum(n, 1)[:, None]
    rms = np.sqrt(np.bincount(cell, (res ** 2).sum(1), bins[0] * bins[1]) / np.maximum(n, 1))
    cx, cy = np.meshgrid((ex[:-1] + ex[1:]) / 2, (ey[:-1] + ey[1:]) / 2, indexing="ij")
    key_um = float(np.round(max(np.percentile(np.hypot(mean[:, 0], mean[:, 1])[n > 0], 90), 0.1), 1)) if n.any() else 1.0
    scale = key_um / (0.4 * min(w / bins[0], h / bins[1]))     # µm per mm of arrow: the key fills 40 % of a cell
    ok = n > 0
    q = axes[0].quiver(cx.ravel()[ok], cy.ravel()[ok], mean[ok, 0], mean[ok, 1], rms[ok], angles="xy",
                       scale_units="xy", scale=scale, width=0.006, cmap="viridis")
    fig.colorbar(q, ax=axes[0], label="RMS of the cell's residuals (µm)")
    axes[0].quiverkey(q, w / 2 - 4, h / 2 + 3.5, key_um, f"key: {key_um:g} µm", labelpos="W", coordinates="data",
                      fontproperties={"size": 8})
    for x, y, k in zip(cx.ravel()[ok], cy.ravel()[ok], n[ok]):
        axes[0].text(x, y - 0.4 * h / bins[1], f"n={k}", ha="center", fontsize=6, color="0.4")
    axes[0].add_patch(plt.Rectangle((-w / 2, -h / 2), w, h, fill=False))
    axes[0].set(xlim=(-w / 2 - 2, w / 2 + 2), ylim=(-h / 2 - 2, h / 2 + 6), aspect="equal",
                xlabel="a (mm, right)", ylabel="b (mm, direction of flight)")
    axes[0].set_title(f"{red.site.name}: mean reprojection residual per cell of the format", fontsize=10)
    sig_um = np.median(obs.sigma_mm) * 1e3
    axes[1].hist(res.ravel(), 60, color="0.4", label="a and b residuals of every reading")
    axes[1].axvline(-sig_um, color="k", ls="--", lw=1, label=f"± median stated σ ({sig_um:.1f} µm)")
    axes[1].axvline(sig_um, color="k", ls="--", lw=1)
    axes[1].set(xlabel="residual (µm on the film)", ylabel="number of residuals",
                title=f"{res.shape[0]} readings: RMS {np.sqrt(np.mean(res ** 2)):.1f} µm")
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def sigma0_history(red, path):
    """σ₀ of the bundle adjustment against iteration (the bundle's counterpart of Jones' Fig. 8)."""
    h = red.history
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot([x["iteration"] for x in h], [x["sigma0"] for x in h], marker="o")
    ax.axhline(1.0, color="k", ls="--", lw=1, label="σ₀ = 1: residuals as the readings' stated σ")
    ax.set(xlabel="iteration", ylabel="σ₀ (a-posteriori unit weight)",
           title=f"{red.site.name}: bundle adjustment, σ₀ per Levenberg–Marquardt step")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def radius_differences(bundle, jones, path):
    """Per feature, the bundle's radius minus Jones' — on the site (left) and against Jones' σ (right)."""
    jb = {f: i for i, f in enumerate(jones.feature_ids[jones.radii.feature])}
    k = np.array([jb[f] for f in bundle.feature_ids])
    d = (bundle.radii.radius_km - jones.radii.radius_km[k]) * 1e3
    s = jones.radii.sigma_mean_m[k]
    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    lim = float(np.percentile(np.abs(d), 98)) or 1.0
    sc = axes[0].scatter(bundle.radii.lon_deg, bundle.radii.lat_deg, c=d, cmap="RdBu_r", vmin=-lim, vmax=lim, s=14)
    fig.colorbar(sc, ax=axes[0], label="bundle − Jones radius (m)")
    axes[0].set(xlabel="longitude (°E)", ylabel="latitude (°)", aspect="equal",
                title=f"{bundle.site.name}: bundle − Jones per feature (mean {d.mean():+.1f} m)")
    axes[1].scatter(s, d, s=10, color="0.3")
    axes[1].axhline(0, color="k", lw=0.5)
    axes[1].set(xlabel="Jones' σ of the feature's mean radius (m)", ylabel="bundle − Jones radius (m)",
                title=f"{d.size} features: RMS difference {np.sqrt(np.mean(d ** 2)):.1f} m")
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)
