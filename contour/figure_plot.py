"""Picture of the figure fits: radius against longitude with the fitted equatorial ellipse."""
import numpy as np

from pipeline.geometry.frames import latlon_radius
from contour.figures import plt, save_figure


def figure_plot(points_km, doc, path, title="figure fits"):
    lat, lon, r = latlon_radius(points_km)
    fig, ax = plt.subplots(figsize=(10, 5))
    ax.plot(lon, r, ".", ms=2, color="0.5", label=f"features ({r.size})")
    ll = np.linspace(lon.min() - 5, lon.max() + 5, 400)
    for name, style in (("ellipse", "-"), ("sphere", "--"), ("triaxial", ":")):
        f = doc["fits"][name]
        A = np.array([f["a_km"], f["b_km"], f["c_km"]])
        u = np.stack([np.cos(np.radians(ll)), np.sin(np.radians(ll)), np.zeros_like(ll)], 1)
        ax.plot(ll, (u ** 2 / A ** 2).sum(1) ** -0.5, style, lw=1.5,
                label=f"{name}: a={f['a_km']:.3f} b={f['b_km']:.3f} km (rms {f['rms_m']:.0f} m)")
    ax.axhline(doc["mean_radius_km"], color="k", lw=0.8,
               label=f"mean radius {doc['mean_radius_km']:.3f} km ± {doc['sigma_mean_m']:.0f} m")
    ax.set(xlabel="longitude (°E)", ylabel="radius (km)", title=title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)
