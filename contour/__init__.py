"""lunarshape.contour — depth matrix, contour charts as Jones drew them, GeoTIFF, 3-D view, report."""
