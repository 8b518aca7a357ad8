"""Files: reading with checks that name file and line, atomic writing, publication of output sets,
the site and camera files, the film covariance. Nothing here knows an estimator."""
