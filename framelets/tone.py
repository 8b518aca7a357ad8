"""The gray-level tone of a framelet scan, from its gray scales.

Each gray wedge of the edge data is a row of steps of known transmittance T (the camera file's
``gray_steps``); the scan's level of a step is modelled as

    level = gain · T^γ,

a power law (the film's and the re-recording's non-linearity) with a gain (exposure, the local
banding). A straight line in log level against log T, fitted robustly (weighted by the level: the noise is
about constant in level) over every step of the framelet's wedges, gives γ and the gain; :meth:`Tone.linearise` turns scan levels back into
transmittance. A step beyond 5 × the scatter of the others (a gray scale in the dimmed end of a
scan line, a speck) is left out, one at a time.

Accuracy: γ to about 0.01 on rendered framelets with two gray scales (tests); the gain holds where
it was measured, along the edge-data strip — banding along the sweep changes it by a few per cent
across the framelet.

References
----------
Jones 1969, "Lunar Orbiter photographic data characteristics": the pre-exposed gray scales of the
edge data, for the photometric calibration of each framelet.
"""
from dataclasses import dataclass

import numpy as np


@dataclass
class Tone:
    gamma: float
    gain: float
    rms_log: float     # scatter of the steps used about the line, in natural log of the level
    n_steps: int       # steps used
    n_rejected: int    # steps left out

    def linearise(self, level):
        """Transmittance of scan levels (0..1) under this tone."""
        return (np.clip(np.asarray(level, float), 1e-6, None) / self.gain) ** (1.0 / self.gamma)

    def to_dict(self):
        return {"gamma": self.gamma, "gain": self.gain, "rms_log": self.rms_log, "n_steps": self.n_steps,
                "n_rejected": self.n_rejected}


def fit_tone(levels, transmittance):
    """Fit ``level = gain · T^γ`` to step levels (n, m) of gray scales with step transmittances (m,).

    The line in log level is weighted by the level squared: the scan's noise is about the same at
    every level, so a step's log level scatters as σ / level (the wedge's darker steps, 0.1 of the
    brightest, would otherwise count as much as the bright ones). NaN levels (a step off the scan,
    or in its dimmed end) are left out. Returns a :class:`Tone`, or None with fewer than four
    usable steps.
    """
    L = np.asarray(levels, float).reshape(-1)
    T = np.broadcast_to(np.asarray(transmittance, float), np.shape(levels)).reshape(-1)
    ok = np.isfinite(L) & (L > 1e-3) & (T > 0)
    if ok.sum() < 4:
        return None
    x, y, w = np.log(T[ok]), np.log(L[ok]), L[ok]
    keep = np.ones(x.size, bool)

    def line(sel):
        A = np.stack([x[sel], np.ones(sel.sum())], 1) * w[sel, None]
        (g, c), *_ = np.linalg.lstsq(A, y[sel] * w[sel], rcond=None)
        return g, c

    # one step at a time: the worst (in σ: residual × level), if it lies beyond 5 × the scatter of
    # the others (a few steps give too rough a median scale for a fixed cut)
    for _ in range(x.size // 4):
        g, c = line(keep)
        r = (y - (g * x + c)) * w
        idx = np.flatnonzero(keep)
        worst = idx[np.argmax(np.abs(r[idx]))]
        others = np.sqrt(np.mean(np.delete(r[idx], np.argmax(np.abs(r[idx]))) ** 2)) + 1e-4
        if abs(r[worst]) < 5 * others or keep.sum() <= 4:
            break
        keep[worst] = False
    g, c = line(keep)
    r = y - (g * x + c)
    rms = float(np.sqrt(np.mean(r[keep] ** 2)))
    return Tone(float(g), float(np.exp(c)), rms, int(keep.sum()), int(ok.sum() - keep.sum()))
