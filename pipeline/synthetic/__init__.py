"""Synthetic data with known truth: the simulated sites, their terrain and scenes, the rendered
film, the Apollo strip and the precision designs of the self-calibrating bundle adjustment."""
