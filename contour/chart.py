"""Contour charts of a site as Jones drew them (Jones 1969 figs. 10–15).

Elevations above a reference sphere (1735.000 km), contour interval 100 m, cylindrical projection
tangent at the equator (plate carrée: one degree of latitude and of longitude are the same length
on the chart), a scale bar 10′ ≡ 5047 m at 1735 km (geodesic length on the reference sphere from
GeographicLib), the features as small marks and Jones' Table II comparison points (V/H sensor radii)
as black dots. PNG and SVG; the depth matrix also as a GeoTIFF in the IAU 2015 lunar CRS.
"""
from pathlib import Path

import numpy as np
from geographiclib.geodesic import Geodesic

from pipeline.io.files import FILE_MODE
from pipeline.moon import JONES_REFERENCE_SPHERE_KM
import matplotlib

from contour.figures import plt, save_figure
from contour.depth import depth_matrix

CONTOUR_INTERVAL_M = 100.0


def scale_bar_m(reference_km, arc_min=10.0):
    """Ground length (m) of ``arc_min`` minutes of arc along the equator of the reference sphere."""
    return Geodesic(reference_km * 1e3, 0.0).Inverse(0.0, 0.0, 0.0, arc_min / 60.0)["s12"]


def _deg_min(x, pos=None, hemi="EW"):
    s = hemi[0] if x >= 0 else hemi[1]
    d = abs(x)
    deg = int(np.floor(d + 1e-9))
    mins = (d - deg) * 60
    return f"{deg}°{mins:02.0f}′{s}"


def draw_chart(ax, dm, lat, lon, comparison=(), title="", interval_m=CONTOUR_INTERVAL_M):
    """Draw a depth matrix as a contour chart on ``ax``; returns the contour set."""
    z = dm.elevation_m
    lo = np.floor(np.nanmin(z) / interval_m) * interval_m
    hi = np.ceil(np.nanmax(z) / interval_m) * interval_m
    levels = np.arange(lo, hi + interval_m, interval_m)
    LON, LAT = np.meshgrid(dm.lon_deg, dm.lat_deg)
    # a colour ramp without white at either end, so that no level reads as a hole
    cmap = matplotlib.colors.LinearSegmentedColormap.from_list(
        "relief", plt.get_cmap("gist_earth")(np.linspace(0.15, 0.85, 256)))
    ax.set_facecolor("0.93")          # cells left unfilled (no data near) read as grey, not as paper
    filled = ax.contourf(LON, LAT, z, levels=levels, cmap=cmap, alpha=0.6)
    cs = ax.contour(LON, LAT, z, levels=levels, colors="k", linewidths=0.6)
    labels = ax.clabel(cs, levels, fmt="%d", fontsize=6, inline_spacing=2)
    for t in labels:                  # upright whatever the line's course (a label along a line
        t.set_rotation(0)             # heading south reads upside down otherwise)
    # extrapolated (outside the convex hull of the features): lightly hatched
    ext = np.where(dm.extrapolated & np.isfinite(z), 1.0, np.nan)
    with matplotlib.rc_context({"hatch.linewidth": 0.3, "hatch.color": "0.4"}):
        ax.contourf(LON, LAT, ext, levels=[0.5, 1.5], colors="none", hatches=["//"])
    ax.plot(lon, lat, "+", color="0.25", ms=3, mew=0.6)
    for c in comparison:
        ax.plot(c["lon_deg"], c["lat_deg"], "o", color="k", ms=6)
        ax.annotate(f"{c['point']}: V/H {c['vh_radius_km']:.2f} km", (c["lon_deg"], c["lat_deg"]),
                    xytext=(5, 5), textcoords="offset points", fontsize=7,
                    bbox=dict(fc="w", ec="none", alpha=0.7, pad=0.5))
    ax.set_aspect("equal")   # cylindrical, tangent at the equator
    ax.xaxis.set_major_formatter(lambda x, p: _deg_min(x, p, "EW"))
    ax.yaxis.set_major_formatter(lambda y, p: _deg_min(y, p, "NS"))
    ax.tick_params(labelsize=7)
    ax.set_xlabel("selenographic longitude (plate carrée, tangent at the equator)", fontsize=8)
    ax.set_ylabel("selenographic latitude", fontsize=8)
    ax.set_title(title, fontsize=10)
    _legend(ax, bool(comparison), dm)
    return cs, filled


def _legend(ax, with_comparison, dm):
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    h = [Line2D([], [], ls="none", marker="+", color="0.25", ms=5, label="feature (radius measured)"),
         Patch(fc="none", ec="0.4", hatch="//", lw=0.3, label="outside the features' hull: extrapolated"),
         Patch(fc="0.93", ec="0.6", lw=0.3, label=f"no contours: farther than {dm.max_extrapolation_deg:g}° "
                                                   "from every feature")]
    if with_comparison:
        h.append(Line2D([], [], ls="none", marker="o", color="k", ms=5,
                        label="Jones' Table II point: V/H sensor radius"))
    ax.legend(handles=h, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2, fontsize=7, frameon=False)


def _scale_bar(ax, reference_km):
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    L = 10.0 / 60.0
    xb, yb = x0 + 0.05 * (x1 - x0), y0 + 0.05 * (y1 - y0)
    ax.plot([xb, xb + L], [yb, yb], color="k", lw=3, solid_capstyle="butt")
    ax.text(xb + L / 2, yb + 0.03 * (y1 - y0), f"10′ ≡ {scale_bar_m(reference_km):.0f} m",
            ha="center", va="bottom", fontsize=8, bbox=dict(fc="w", ec="none", alpha=0.8, pad=1))


def write_geotiff(dm, path):
    """Write the depth matrix as a GeoTIFF a GIS reads without help.

    The band holds heights in metres **above the CRS sphere** (IAU_2015:30100, radius 1737.4 km),
    so the values and the CRS agree; the chart's reference (Jones' 1735.000 km by default) is
    recorded as metadata with the offset to it (``chart_reference_km``,
    ``add_to_get_height_above_chart_reference_m``). Band unit ``m`` and a description, NaN as
    nodata, DEFLATE compression with a floating-point predictor, 256 × 256 tiles and overviews when
    the grid is larger than a tile. The CRS is written as its WKT with the ESRI PE citation, and the
    IAU code in the metadata (GeoTIFF has no key for IAU codes).
    """
    import os
    import tempfile
    import rasterio
    from affine import Affine
    from pyproj import CRS
    from pipeline.moon import LDEM_REFERENCE_KM
    crs = CRS("IAU_2015:30100")
    sphere_km = crs.ellipsoid.semi_major_metre / 1e3
    assert abs(sphere_km - LDEM_REFERENCE_KM) < 1e-9
    dlat = abs(dm.lat_deg[1] - dm.lat_deg[0])
    dlon = dm.lon_deg[1] - dm.lon_deg[0]
    tr = Affine.translation(dm.lon_deg[0] - dlon / 2, dm.lat_deg[0] + dlat / 2) @ Affine.scale(dlon, -dlat)
    offset_m = (dm.reference_km - sphere_km) * 1e3                  # chart reference − CRS sphere
    height_m = (dm.elevation_m + offset_m).astype("float32")
    rows, cols = height_m.shape
    tiled = rows > 256 or cols > 256
    opts = dict(compress="deflate", predictor=3, geotiff_keys_flavor="ESRI_PE")
    if tiled:
        opts.update(tiled=True, blockxsize=256, blockysize=256)
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.fchmod(fd, FILE_MODE)
    os.close(fd)
    try:
        with rasterio.open(tmp, "w", driver="GTiff", width=cols, height=rows, count=1, dtype="float32",
                           crs=crs.to_wkt(), transform=tr, nodata=np.nan, **opts) as ds:
            ds.write(height_m, 1)
            ds.set_band_unit(1, "m")
            ds.set_band_description(1, f"height above the IAU 2015 lunar sphere ({sphere_km:.1f} km), m")
            ds.update_tags(crs_code="IAU_2015:30100", crs_sphere_km=f"{sphere_km:.1f}",
                           chart_reference_km=f"{dm.reference_km:.3f}",
                           add_to_get_height_above_chart_reference_m=f"{-offset_m:.1f}",
                           source="lunarshape depth matrix (thin-plate spline of the features' radii)")
            ds.update_tags(1, units="m", masked="NaN: farther than the extrapolation limit from every feature")
            if tiled:
                ds.build_overviews([f for f in (2, 4, 8, 16) if max(rows, cols) // f >= 64] or [2])
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def chart_figure(red, reference_km=JONES_REFERENCE_SPHERE_KM):
    """The contour chart of a reduced site as a matplotlib figure; returns (figure, depth matrix)."""
    import textwrap
    r = red.radii
    dm = depth_matrix(r.lat_deg, r.lon_deg, r.radius_km, r.sigma_mean_m, reference_km)
    fig, ax = plt.subplots(figsize=(9, 9 * dm.lat_deg.size / max(dm.lon_deg.size, 1) + 1.5))
    from contour.accuracy import accuracy_statement
    statement = accuracy_statement(float(np.median(r.sigma_mean_m)), CONTOUR_INTERVAL_M)
    # wrapped: the map-accuracy statement is wider than a narrow site's chart
    title = textwrap.fill(f"Site I {red.site.name[1:]} — elevations above {reference_km:.3f} km, contour "
                          f"interval {CONTOUR_INTERVAL_M:.0f} m", 90) + "\n" + textwrap.fill(statement, 90)
    _, filled = draw_chart(ax, dm, r.lat_deg, r.lon_deg, red.site.comparison, title)
    from mpl_toolkits.axes_grid1 import make_axes_locatable
    cax = make_axes_locatable(ax).append_axes("right", size="2%", pad=0.1)    # as tall as the chart
    fig.colorbar(filled, cax=cax, label=f"elevation above {reference_km:.3f} km (m)")
    _scale_bar(ax, reference_km)
    fig.tight_layout()
    return fig, dm


def site_chart(red, out_dir, reference_km=JONES_REFERENCE_SPHERE_KM):
    """Contour chart (PNG, SVG) and depth matrix (GeoTIFF) of a reduced site."""
    fig, dm = chart_figure(red, reference_km)
    out = Path(out_dir)
    save_figure(fig, out / "contour.png", dpi=150)
    save_figure(fig, out / "contour.svg")
    plt.close(fig)
    write_geotiff(dm, out / "depth.tif")
    return dm
