"""The sample data of lunarshape, installed as ``pipeline.samples``: Jones' Table I sites
(``sites/*.toml``), the cameras (``cameras/*.toml``), LOLA LDEM_4 (``terrain/``) and the accepted
regression results (``regression.json``). Data only; see each folder's files for provenance."""
