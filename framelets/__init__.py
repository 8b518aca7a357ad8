"""lunarshape.framelets — film reduction: Lunar Orbiter framelet scans to photographic coordinates.

The film format (``film.py``) is defined once, from the camera file, and used both to render
synthetic scans (``render.py``) and to detect marks in real or rendered ones.
"""
