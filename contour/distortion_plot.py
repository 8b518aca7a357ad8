"""The picture of a calibration (``distortion.png``): the balanced radial distortion δ′(r) and the
decentering profile P(r), each with its ±1σ band (Kenefick 1971 §2.3)."""
import numpy as np
from contour.figures import plt, save_figure


def _pm(q, fmt, unit=""):
    """"value ± σ" of a {"value", "sigma"} entry ("weak (± σ)" when flagged weak); "undetermined" for
    a missing value (φ₀ without decentering carried), the σ left out where it is missing."""
    v, s = q.get("value"), q.get("sigma")
    if v is None or not np.isfinite(v):
        return "undetermined"
    if s is None or not np.isfinite(s):
        return f"{v:{fmt}}{unit}"
    return f"{v:{fmt}}{unit}" + (f", weak (σ {s:{fmt}}{unit})" if q.get("weak") else f" ± {s:{fmt}}{unit}")


def plot_distortion(doc, path, title):
    t = doc["table"] + [doc["corner"]]
    r = np.array([x["r_mm"] for x in t])
    d = np.array([x["delta_um"] for x in t])
    sd = np.array([x["sigma_delta_um"] for x in t])
    P = np.array([x["P_um"] for x in t])
    sP = np.array([x["sigma_P_um"] for x in t])
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    ax[0].plot(r, d, "k-")
    ax[0].fill_between(r, d - sd, d + sd, color="0.8", label="±1σ")
    ax[0].axhline(0, color="0.5", lw=0.5)
    ax[0].axvline(doc["balance_radius_mm"], color="0.5", lw=0.5, ls=":")
    ax[0].set_xlabel("r (mm)")
    ax[0].set_ylabel("δ′ (µm), positive outward")
    ax[0].set_title(f"balanced radial distortion, c′ = {_pm(doc['c_balanced_mm'], '.3f')} mm", fontsize=9)
    ax[0].legend(fontsize=8)
    ax[1].plot(r, P, "k-")
    ax[1].fill_between(r, np.maximum(P - sP, 0), P + sP, color="0.8", label="±1σ")
    ax[1].set_xlabel("r (mm)")
    ax[1].set_ylabel("P(r) (µm)")
    ph = doc["phase_angle_deg"]
    ax[1].set_title(f"decentering profile, φ₀ = {_pm(ph, '.0f', '°')}", fontsize=9)
    ax[1].legend(fontsize=8)
    fig.suptitle(f"{title} — δ′ zero at r₀ = {doc['balance_radius_mm']:g} mm; c′ = c/(1 + K(r₀))", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
