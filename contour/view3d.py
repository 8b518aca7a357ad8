"""A 3-D view of a site: its features and the interpolated surface, rendered off-screen (pyvista).

The depth matrix (:mod:`contour.depth`) becomes a structured surface in local metric coordinates
about the site's centre — east and north in km on the reference sphere (x = Δλ·cos φ₀·R,
y = Δφ·R), up the elevation above the reference sphere, exaggerated so that the few hundred
metres of relief over tens of kilometres can be seen — coloured by elevation; the features are
spheres at their own radii, so a feature above or below the surface shows what the interpolation
smoothed. Rendered without a display (VTK's off-screen path: EGL or OSMesa), written as PNG.
"""
import numpy as np


def local_xyz_km(lat_deg, lon_deg, elevation_m, lat0_deg, lon0_deg, radius_km, exaggeration):
    """East, north (km on the sphere of ``radius_km``) and exaggerated up (km) about (lat0, lon0)."""
    lat, lon = np.asarray(lat_deg, float), np.asarray(lon_deg, float)
    dlon = np.mod(lon - lon0_deg + 180.0, 360.0) - 180.0        # a site across ±180° stays whole
    x = np.radians(dlon) * np.cos(np.radians(lat0_deg)) * radius_km
    y = np.radians(lat - lat0_deg) * radius_km
    return x, y, np.asarray(elevation_m, float) * 1e-3 * exaggeration


def site_view_3d(dm, lat_deg, lon_deg, radius_km, path, title="", exaggeration=10.0, size=(1200, 800)):
    """Render the depth matrix ``dm`` and the features (lat, lon, radius km) to the PNG ``path``.

    Returns the path. Cells left NaN in the depth matrix (beyond the extrapolation limit) are
    left out of the surface.
    """
    import pyvista as pv
    try:                                   # the display probe's warning is no news off-screen
        import vtk
        vtk.vtkLogger.SetStderrVerbosity(vtk.vtkLogger.VERBOSITY_OFF)
        vtk.vtkObject.GlobalWarningDisplayOff()
    except (ImportError, AttributeError):
        pass
    lat0, lon0 = float(np.mean(dm.lat_deg)), float(np.mean(dm.lon_deg))
    LON, LAT = np.meshgrid(dm.lon_deg, dm.lat_deg)
    x, y, z = local_xyz_km(LAT, LON, np.nan_to_num(dm.elevation_m, nan=0.0), lat0, lon0, dm.reference_km,
                           exaggeration)
    grid = pv.StructuredGrid(x, y, z)
    grid["elevation (m)"] = np.nan_to_num(np.asarray(dm.elevation_m, float), nan=0.0).ravel(order="F")
    grid["filled"] = np.isfinite(np.asarray(dm.elevation_m, float)).astype(float).ravel(order="F")
    # only cells whose every corner is filled: no walls down to a stand-in elevation
    grid = grid.threshold(value=0.5, scalars="filled", all_scalars=True)
    fx, fy, fz = local_xyz_km(lat_deg, lon_deg, (np.asarray(radius_km) - dm.reference_km) * 1e3, lat0, lon0,
                              dm.reference_km, exaggeration)
    p = pv.Plotter(off_screen=True, window_size=size)
    p.set_background("white")
    p.add_mesh(grid, scalars="elevation (m)", cmap="gist_earth", show_edges=False,
               scalar_bar_args={"title": f"elevation above {dm.reference_km:.3f} km (m)", "color": "black",
                                "fmt": "%.0f"})
    p.add_points(np.stack([fx, fy, fz], 1), color="red", point_size=7, render_points_as_spheres=True)
    # VTK's cube axes leave out the east axis seen from the south at this angle: its extent is in the title
    p.add_text(f"{title}\nvertical exaggeration ×{exaggeration:g}; x east {np.nanmin(x):.0f} to {np.nanmax(x):.0f} km, "
               f"y north (km)", font_size=10, color="black")
    p.show_bounds(xtitle="east (km)", ytitle="north (km)", ztitle=f"up (km ×{exaggeration:g})", color="black")
    p.camera_position = "xy"
    p.camera.elevation = -50      # from the south, 40° above the horizon
    p.camera.zoom(1.15)           # room for the tick labels at the ends
    p.screenshot(str(path))
    p.close()
    return path
