"""Measuring on the scans: features found, carried to every photograph by image matching, their
blunders screened by forward intersection and their error model fitted to the closure."""
