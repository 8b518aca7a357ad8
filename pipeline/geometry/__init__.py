"""Geometry: the frames, the orbit, the camera and its lens, the rays and the figure of the Moon.

Pure numerical functions shared by both estimators and the simulation; they import nothing of the
package but :mod:`pipeline.moon`, :mod:`pipeline.errors` and :mod:`pipeline.blas`.
"""
